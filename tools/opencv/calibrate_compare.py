#!/usr/bin/env python3
"""Three camera calibrations of each real set, side by side (docs/calibrate.md):

1. `acv calibrate camera` (acv's corners, acv's bundle),
2. OpenCV `calibrateCameraExtended` on acv's corners (from `acv detect`, the same images),
3. OpenCV `calibrateCameraExtended` on OpenCV's own corners (findChessboardCornersSB with
   EXHAUSTIVE | ACCURACY, cv2.setRNGSeed(0) before each call): read from
   tests/data/real_sets/sb_corners.json, which tools/opencv/real_sets.py writes with exactly this
   call (`--rerun-sb` runs SB here instead, minutes per large set).

All three in the same lens model (the acv flags map to CALIB_FIX_K3 / CALIB_ZERO_TANGENT_DIST),
with RMS reprojection error, fx, fy, cx, cy +- 1 sigma, and the time of each bundle (OpenCV
single-threaded). Prints a Markdown table.

    pip install opencv-python-headless
    cargo build --release --bin acv
    python3 tools/opencv/calibrate_compare.py [--rerun-sb]    # from the repository root
"""
import json
import os
import subprocess
import sys
import time

import cv2
import numpy as np

# set, pattern (cols, rows), square size (mm, or 1 unit when unknown), acv flags
SETS = [
    ("boofcv_sony_dsc_hx5v_640x480", (6, 4), 30.0, ["--fix-k3", "--fix-tangential"]),
    ("boofcv_sony_dsc_hx5v_640x480", (6, 4), 30.0, ["--fix-k3"]),
    ("real-chessboards", (7, 7), 1.0, ["--fix-k3"]),
    ("photonvision_gloworm_1920x1080", (8, 6), 25.4, ["--fix-k3"]),
    ("galaxy_s8_phone_4032x2268", (9, 6), 1.0, ["--fix-k3"]),
]


def cv_flags(acv_flags):
    f = 0
    if "--fix-k3" in acv_flags:
        f |= cv2.CALIB_FIX_K3
    if "--fix-tangential" in acv_flags:
        f |= cv2.CALIB_ZERO_TANGENT_DIST
    return f


def board_points(cols, rows, square):
    return np.array([[i * square, j * square, 0.0] for j in range(rows) for i in range(cols)], np.float32)


def opencv_calibrate(obj, img, size, flags):
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    rms, k, d, _, _, std, _, _ = cv2.calibrateCameraExtended(obj, img, size, None, None, flags=flags)
    dt = time.perf_counter() - t0
    s = std.ravel()
    return {"rms": rms, "fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2],
            "sfx": s[0], "sfy": s[1], "scx": s[2], "scy": s[3], "n": len(img), "t": dt}


def row(name, r):
    return (f"| {name} | {r['n']} | {r['rms']:.3f} | {r['fx']:.2f} ± {r['sfx']:.2f} | {r['fy']:.2f} ± {r['sfy']:.2f} "
            f"| {r['cx']:.2f} ± {r['scx']:.2f} | {r['cy']:.2f} ± {r['scy']:.2f} | {r['t'] * 1000:.0f} ms |")


def main():
    rerun_sb = "--rerun-sb" in sys.argv[1:]
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    acv = os.path.join(root, "target", "release", "acv")
    data = os.path.join(root, "..", "shared", "data")
    with open(os.path.join(root, "tests", "data", "real_sets", "sb_corners.json")) as fh:
        sb_ref = json.load(fh)["sets"]
    print("| set, model | calibration | views | RMS px | fx | fy | cx | cy | bundle time |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, (cols, rows), square, flags in SETS:
        d = os.path.join(data, name)
        if not os.path.isdir(d):
            sys.exit(f"{d} is missing")
        files = sorted(os.path.join(d, f) for f in os.listdir(d) if f.lower().endswith((".jpg", ".png", ".tif", ".tiff")))
        label = f"{name} ({' '.join(flags)})"
        # 1. acv end to end (its time includes detection; the bundle alone is timed in the bench).
        t0 = time.perf_counter()
        out = subprocess.run([acv, "calibrate", "camera", "--board", f"{cols}x{rows}", "--square-mm", str(square),
                              "--json", *flags, *files], capture_output=True, text=True)
        dt = time.perf_counter() - t0
        if out.returncode != 0:
            print(f"| {label} | acv | failed: {out.stderr.strip()} |")
            continue
        j = json.loads(out.stdout)
        s = j["std"]
        r = {"rms": j["rms_px"], "fx": j["fx"], "fy": j["fy"], "cx": j["cx"], "cy": j["cy"], "sfx": s["fx"],
             "sfy": s["fy"], "scx": s["cx"], "scy": s["cy"], "n": len(j["views_used"]), "t": dt}
        print(row(f"{label} | acv (detect + bundle)", r))
        size = (j["image"]["width"], j["image"]["height"])
        # 2. OpenCV on acv's corners, the same views acv used.
        obj, img = [], []
        for f in j["views_used"]:
            det = json.loads(subprocess.run([acv, "detect", f, "--board", f"{cols}x{rows}"], capture_output=True,
                                            text=True, check=True).stdout)
            pts = np.array([[c["x"], c["y"]] for c in det["corners"]], np.float32)
            ij = [(c["i"], c["j"]) for c in det["corners"]]
            obj.append(np.array([[i * square, jj * square, 0.0] for i, jj in ij], np.float32))
            img.append(pts.reshape(-1, 1, 2))
        print(row(f"{label} | OpenCV on acv's corners", opencv_calibrate(obj, img, size, cv_flags(flags))))
        # 3. OpenCV end to end with SB.
        obj, img = [], []
        for f in files:
            if rerun_sb:
                g = cv2.imread(f, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
                cv2.setRNGSeed(0)
                ok, c = cv2.findChessboardCornersSB(g, (cols, rows),
                                                    flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
            else:
                e = sb_ref[name]["images"][os.path.basename(f)]
                ok, c = e["found"], np.array(e["corners"], np.float32)
            if ok:
                obj.append(board_points(cols, rows, square))
                img.append(c.reshape(-1, 1, 2).astype(np.float32))
        print(row(f"{label} | OpenCV on SB's corners", opencv_calibrate(obj, img, size, cv_flags(flags))))


if __name__ == "__main__":
    main()
