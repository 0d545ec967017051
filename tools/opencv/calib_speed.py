#!/usr/bin/env python3
"""OpenCV calibrateCamera on the corners `cargo run --release -p acv-calib --example calib_speed`
wrote (target/calib_speed_corners.json), the same model (k3 fixed), one thread, median of 7.

    pip install opencv-python-headless
    python3 tools/opencv/calib_speed.py       # from the repository root
"""
import json
import os
import time

import cv2
import numpy as np

root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
d = json.load(open(os.path.join(root, "target", "calib_speed_corners.json")))
obj = [np.array(v["points"], np.float32) for v in d["views"]]
img = [np.array(v["pixels"], np.float32).reshape(-1, 1, 2) for v in d["views"]]
cv2.setNumThreads(1)
times = []
for _ in range(7):
    t0 = time.perf_counter()
    rms, k, dist, _, _ = cv2.calibrateCamera(obj, img, (d["width"], d["height"]), None, None, flags=cv2.CALIB_FIX_K3)
    times.append(time.perf_counter() - t0)
times.sort()
print(f"OpenCV {cv2.__version__} calibrateCamera: {len(obj)} views x {len(obj[0])} corners, median {times[3] * 1e3:.1f} ms, RMS {rms:.4f} px")
