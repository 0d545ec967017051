#!/usr/bin/env python3
"""Chessboard corners: ACVISION against OpenCV on the same rendered frames, in the same run.

Renders (or reuses) the frames of `tools/profile/corner_bench.rs`, times OpenCV's
findChessboardCornersSB (with and without CALIB_CB_ACCURACY) and findChessboardCorners +
cornerSubPix on each, and prints one markdown table: time per frame, RMS error against the
renderer's exact truth, bias, amplitude of the phase-periodic error (error against the corner's
sub-pixel phase, first harmonic), and the depth bias at 5 m that the apparent pattern scale
implies (dZ = -Z (s - 1) for a similarity fit of the detected to the true corners).

usage: python3 tools/opencv/opencv_chessboard.py [--dir DIR] [--no-render]
"""
import argparse, json, math, os, subprocess, sys, time

import cv2
import numpy as np

Z_MM = 5000.0


def match(truth_xy, det_xy):
    """Error of each detected corner against its nearest true corner."""
    d = det_xy[:, None, :] - truth_xy[None, :, :]
    k = np.argmin((d ** 2).sum(-1), axis=1)
    return det_xy - truth_xy[k], truth_xy[k]


def phase_amplitude(err, pos):
    """Amplitude of the first harmonic of the error against the sub-pixel phase, per axis."""
    amps = []
    for a in range(2):
        ph = 2 * math.pi * (pos[:, a] - np.round(pos[:, a]))
        A = np.stack([np.sin(ph), np.cos(ph), np.ones_like(ph)], 1)
        c, *_ = np.linalg.lstsq(A, err[:, a], rcond=None)
        amps.append(math.hypot(c[0], c[1]))
    return max(amps)


def scale_bias_mm(err, pos):
    t = pos - pos.mean(0)
    d = (pos + err) - (pos + err).mean(0)
    s = (d * t).sum() / (t * t).sum()
    return -Z_MM * (s - 1.0)


def stats(errs, poss):
    e = np.concatenate(errs)
    p = np.concatenate(poss)
    rms = math.sqrt((e ** 2).mean())
    bias = np.linalg.norm(e.mean(0))
    amp = phase_amplitude(e, p)
    dz = np.mean([scale_bias_mm(er, po) for er, po in zip(errs, poss)])
    return rms, bias, amp, dz


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="target/corner-bench")
    ap.add_argument("--no-render", action="store_true")
    args = ap.parse_args()
    if not args.no_render:
        subprocess.run(["cargo", "run", "--release", "-q", "-p", "acv-sim", "--example", "corner_bench", "--", args.dir], check=True)
    cv2.setNumThreads(1)
    ours = json.load(open(os.path.join(args.dir, "ours.json")))
    methods = {
        "ACVISION (ML X-junction fit)": [],
        "cv2 findChessboardCornersSB + ACCURACY": [],
        "cv2 findChessboardCornersSB": [],
        "cv2 findChessboardCorners + cornerSubPix": [],
    }
    times = {k: [] for k in methods}
    poss = {k: [] for k in methods}
    missing = {k: 0 for k in methods}
    for fr in ours:
        name = fr["frame"]
        img = cv2.imread(os.path.join(args.dir, name), cv2.IMREAD_GRAYSCALE)
        truth = json.load(open(os.path.join(args.dir, name.replace(".pgm", ".truth.json"))))
        txy = np.array([[c["x"], c["y"]] for c in truth["corners"]])
        dxy = np.array([[c["x"], c["y"]] for c in fr["corners"]])
        e, p = match(txy, dxy)
        k = "ACVISION (ML X-junction fit)"
        methods[k].append(e); poss[k].append(p); times[k].append(fr["time_ms"])

        def run(key, fn):
            best, res = float("inf"), None
            for _ in range(3 if "ACCURACY" in key else 5):
                t0 = time.perf_counter()
                res = fn()
                best = min(best, time.perf_counter() - t0)
            if res is None:
                missing[key] += 1
                return
            e, p = match(txy, res.reshape(-1, 2).astype(np.float64))
            methods[key].append(e); poss[key].append(p); times[key].append(best * 1e3)

        def sb(flags):
            ok, c = cv2.findChessboardCornersSB(img, (9, 6), flags=flags)
            return c if ok else None

        def classic():
            ok, c = cv2.findChessboardCorners(img, (9, 6))
            if not ok:
                return None
            return cv2.cornerSubPix(img, c, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4))

        run("cv2 findChessboardCornersSB + ACCURACY", lambda: sb(cv2.CALIB_CB_ACCURACY))
        run("cv2 findChessboardCornersSB", lambda: sb(0))
        run("cv2 findChessboardCorners + cornerSubPix", classic)
    print(f"{len(ours)} frames 2448x2048 (9x6 board, 30 mm squares at 5 m, 87 px squares, 8-bit, shot + read noise, blur 0.8 px), OpenCV {cv2.__version__}\n")
    print("| method | ms / frame | RMS (px) | bias (px) | phase error (px) | Tz bias at 5 m (mm) | frames failed |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for k in methods:
        if not methods[k]:
            print(f"| {k} | – | – | – | – | – | {missing[k]} |")
            continue
        rms, bias, amp, dz = stats(methods[k], poss[k])
        print(f"| {k} | {np.median(times[k]):.1f} | {rms:.4f} | {bias:.4f} | {amp:.4f} | {dz:+.3f} | {missing[k]} |")


if __name__ == "__main__":
    sys.exit(main())
