"""Camera files written and read by OpenCV itself, for tests/camera_files.rs.

    python3 gen_camera_files.py write    # writes opencv<MAJOR>.yaml with the installed cv2
    python3 gen_camera_files.py check F  # reads F with cv2.FileStorage, prints the values

The committed opencv4.yaml was written by opencv-python-headless 4.x (header `%YAML:1.0`),
opencv5.yaml by 5.x (`%YAML 1.2`); run `write` under each version to regenerate. The camera is
the instrument's (2448x2048, f = 50 mm / 3.45 um) with a full Brown-Conrady set, so every
coefficient position is checked.
"""
import sys

import cv2
import numpy as np

K = np.array([[14492.75, 0.0, 1223.5], [0.0, 14480.25, 1021.75], [0.0, 0.0, 1.0]])
D = np.array([[-0.08, 0.125, 1.5e-4, -2.5e-4, 0.0375]])


def write():
    major = cv2.__version__.split(".")[0]
    name = f"opencv{major}.yaml"
    fs = cv2.FileStorage(name, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 2448)
    fs.write("image_height", 2048)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.release()
    print(f"wrote {name} with OpenCV {cv2.__version__}")


def check(path):
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    k = fs.getNode("camera_matrix").mat()
    d = fs.getNode("distortion_coefficients").mat()
    w = int(fs.getNode("image_width").real())
    h = int(fs.getNode("image_height").real())
    print(f"OpenCV {cv2.__version__}: {w}x{h}")
    print("K =", k.tolist())
    print("D =", d.ravel().tolist())


if __name__ == "__main__":
    if sys.argv[1:] == ["write"]:
        write()
    elif len(sys.argv) == 3 and sys.argv[1] == "check":
        check(sys.argv[2])
    else:
        sys.exit(__doc__)
