#!/usr/bin/env python3
"""OpenCV SB's corners on the real-photo sets, the reference `tests/real_sets.rs` compares with.

For every image of the five sets in ../shared/data/ (pattern sizes from its README.md), runs
findChessboardCornersSB with EXHAUSTIVE | ACCURACY, cv2.setRNGSeed(0) before every call (SB
draws on OpenCV's global random state), on the image read with IMREAD_GRAYSCALE |
IMREAD_IGNORE_ORIENTATION (the pixels acv_frames reads: stored order, Rec. 601 luma), and
writes per image whether SB found the board and its corners in OpenCV's order, to
tests/data/real_sets/sb_corners.json.

    pip install opencv-python-headless
    python3 tools/opencv/real_sets.py            # from the repository root (about 6 min)
"""
import json
import os
import sys
import time

import cv2

SETS = {
    "real-chessboards": (7, 7),
    "galaxy_s8_phone_4032x2268": (9, 6),
    "photonvision_gloworm_1920x1080": (8, 6),
    "boofcv_sony_dsc_hx5v_640x480": (6, 4),
    "boofcv_fisheye_chessboard_640x720": (6, 4),
}
FLAGS = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY


def main():
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    data = os.path.join(root, "..", "shared", "data")
    out = {
        "opencv": cv2.__version__,
        "call": "findChessboardCornersSB(EXHAUSTIVE | ACCURACY), setRNGSeed(0) before each call, "
        "IMREAD_GRAYSCALE | IMREAD_IGNORE_ORIENTATION",
        "sets": {},
    }
    for name, (cols, rows) in SETS.items():
        d = os.path.join(data, name)
        if not os.path.isdir(d):
            sys.exit(f"{d} is missing")
        files = sorted(f for f in os.listdir(d) if f.lower().endswith((".jpg", ".jpeg", ".tif", ".tiff", ".png")))
        images = {}
        t0 = time.time()
        for f in files:
            img = cv2.imread(os.path.join(d, f), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
            cv2.setRNGSeed(0)
            ok, c = cv2.findChessboardCornersSB(img, (cols, rows), flags=FLAGS)
            corners = [[round(float(x), 4), round(float(y), 4)] for x, y in c.reshape(-1, 2)] if ok else []
            images[f] = {"found": bool(ok), "corners": corners}
        n = sum(v["found"] for v in images.values())
        print(f"{name}: SB {n}/{len(files)} ({(time.time() - t0) / len(files):.2f} s/image)", flush=True)
        out["sets"][name] = {"pattern": [cols, rows], "images": images}
    path = os.path.join(root, "tests", "data", "real_sets", "sb_corners.json")
    with open(path, "w") as fh:
        json.dump(out, fh, separators=(",", ":"))
        fh.write("\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
