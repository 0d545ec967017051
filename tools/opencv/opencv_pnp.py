#!/usr/bin/env python3
"""Compare ACVISION's resections with OpenCV's solvePnP on the same data, in the same run.

Runs `cargo run --release --example time_resect` (the paper's scenario: 63 chessboard corners
at 5 m, 0.05 px noise, k1 = -0.08), then times cv2.solvePnP (ITERATIVE, SQPNP, IPPE) and
cv2.solvePnPRefineLM on exactly the same points, pixels, camera matrix and distortion
coefficients, and prints a markdown table: time per solve, the ratio to our refinement
(`refine_6dof`, from the 1 deg / 10 mm start) and to our full pipeline (`resect_6dof`, from
scratch like solvePnP), and the pose difference to our 6-DOF pose and to the truth.

Usage (from anywhere; the repository root is found from this file's location):

    python3 tools/opencv/opencv_pnp.py [--batches 201] [--batch-ms 2] [--json FILE]

`--json FILE` reads a saved `time_resect` output instead of running cargo (then "the same run"
no longer holds for the timings). CARGO_TARGET_DIR is honoured as usual.
"""

import argparse
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import cv2

ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0
ROOT = Path(__file__).resolve().parent.parent


def run_ours(batches, batch_ms):
    cmd = [
        "cargo", "run", "--release", "--quiet", "--example", "time_resect", "--",
        "--batches", str(batches), "--batch-ms", str(batch_ms),
    ]
    print("$ " + " ".join(cmd), file=sys.stderr)
    out = subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.PIPE)
    return json.loads(out.stdout)


def time_batches(f, batches, batch_ms):
    """Median etc. of the time per call (us) over `batches` batches of back-to-back calls."""
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < 0.05:
        f()
        n += 1
    per = (time.perf_counter() - t0) / n
    k = max(1, round(batch_ms * 1e-3 / per))
    ts = []
    for _ in range(batches):
        t = time.perf_counter_ns()
        for _ in range(k):
            f()
        ts.append((time.perf_counter_ns() - t) / k / 1e3)
    ts.sort()
    q = lambda p: ts[round((len(ts) - 1) * p)]
    return {"median": q(0.5), "min": ts[0], "p10": q(0.1), "p90": q(0.9), "solves_per_batch": k}


def pose_diff(ra, ta, rb, tb):
    """(|t_a - t_b| in um, rotation angle between R_a and R_b in arcsec)."""
    dt = np.linalg.norm(np.asarray(ta) - np.asarray(tb)) * 1e3
    c = (np.trace(np.asarray(ra).T @ np.asarray(rb)) - 1.0) / 2.0
    # acos loses precision near 0: use the skew part as well.
    m = np.asarray(ra).T @ np.asarray(rb)
    s = 0.5 * np.linalg.norm([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    return dt, math.atan2(s, c) * ARCSEC_PER_RAD


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, default=201)
    ap.add_argument("--batch-ms", type=float, default=2.0)
    ap.add_argument("--json", help="read a saved time_resect output instead of running cargo")
    args = ap.parse_args()

    d = json.load(open(args.json)) if args.json else run_ours(args.batches, args.batch_ms)
    cv2.setNumThreads(1)

    obj = np.ascontiguousarray(np.array(d["points_mm"], dtype=np.float64))
    img = np.ascontiguousarray(np.array(d["pixels"], dtype=np.float64))
    K = np.array(d["camera_matrix"], dtype=np.float64)
    dist = np.array(d["dist_coeffs"], dtype=np.float64)
    truth_r, truth_t = np.array(d["truth"]["R"]), np.array(d["truth"]["t_mm"])
    start = d["start"]
    rvec0 = np.array(start["rvec"], dtype=np.float64).reshape(3, 1)
    tvec0 = np.array(start["t_mm"], dtype=np.float64).reshape(3, 1)

    # The two camera models must agree: project the truth with OpenCV, compare with our
    # noise-free pixels.
    rv_truth = np.array(d["truth"]["rvec"], dtype=np.float64)
    proj, _ = cv2.projectPoints(obj, rv_truth, truth_t, K, dist)
    model_err = np.abs(proj.reshape(-1, 2) - np.array(d["pixels_clean"])).max()

    ours = {o["name"]: o for o in d["ours"]}
    ref_refine = ours["refine_6dof"]["time_us"]["median"]
    ref_pipe = ours["resect_6dof"]["time_us"]["median"]
    ours6_r = np.array(ours["resect_6dof"]["pose"]["R"])
    ours6_t = np.array(ours["resect_6dof"]["pose"]["t_mm"])

    def rms_px(rvec, tvec):
        p, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
        return float(np.sqrt(np.mean((p.reshape(-1, 2) - img) ** 2)))

    methods = [
        ("cv2 ITERATIVE", "scratch",
         lambda: cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)),
        ("cv2 SQPNP", "scratch",
         lambda: cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)),
        ("cv2 IPPE", "scratch",
         lambda: cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)),
        ("cv2 ITERATIVE + guess", "start",
         lambda: cv2.solvePnP(obj, img, K, dist, rvec0.copy(), tvec0.copy(), True, cv2.SOLVEPNP_ITERATIVE)),
        ("cv2 solvePnPRefineLM", "start",
         lambda: (True,) + cv2.solvePnPRefineLM(obj, img, K, dist, rvec0.copy(), tvec0.copy())),
    ]

    rows = []
    for o in d["ours"]:
        r, t = np.array(o["pose"]["R"]), np.array(o["pose"]["t_mm"])
        rows.append({
            "method": "ours " + o["name"],
            "start": "start" if o["kind"] == "refine" else "scratch",
            "time": o["time_us"],
            "to_ours": pose_diff(r, t, ours6_r, ours6_t) if o["name"] != "resect_6dof" else (0.0, 0.0),
            "to_truth": pose_diff(r, t, truth_r, truth_t),
            "rms": o["rms_px"],
        })
    for name, kind, f in methods:
        ok, rvec, tvec = f()[:3]
        if not ok:
            print(f"{name}: failed", file=sys.stderr)
            continue
        r, _ = cv2.Rodrigues(rvec)
        t = tvec.reshape(3)
        rows.append({
            "method": name,
            "start": kind,
            "time": time_batches(f, args.batches, args.batch_ms),
            "to_ours": pose_diff(r, t, ours6_r, ours6_t),
            "to_truth": pose_diff(r, t, truth_r, truth_t),
            "rms": rms_px(rvec, tvec),
        })

    # What a minimal cv2 call costs from Python (binding and array conversion overhead).
    rv = np.zeros(3)
    overhead = time_batches(lambda: cv2.Rodrigues(rv), args.batches, args.batch_ms)["median"]

    sc = d["scenario"]
    print(f"Scenario: {sc['description']}; seed {sc['seed']}; refinement start "
          f"{sc['start_offset']['rot_deg']} deg / {sc['start_offset']['t_mm']} mm off the truth.")
    print(f"OpenCV {cv2.__version__}, numpy {np.__version__}, Python {platform.python_version()}, "
          f"cv2.setNumThreads(1). Camera models agree to {model_err:.1e} px "
          f"(cv2.projectPoints of the truth vs our noise-free pixels).")
    print(f"Our options: ResectOptions::with_sigma({d['options']['sigma_px']}) "
          f"(lm.cost_rel_tol {d['options']['cost_rel_tol']:g}).")
    print()
    print("| method | start | time / solve (us), median [p10, p90] | x refine_6dof | x resect_6dof "
          "| vs our 6-DOF: dt (um) | dR (\") | vs truth: dt (um) | dR (\") | rms (px) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        tm = r["time"]
        print(f"| {r['method']} | {r['start']} | {tm['median']:.2f} [{tm['p10']:.2f}, {tm['p90']:.2f}] "
              f"| {tm['median'] / ref_refine:.2f} | {tm['median'] / ref_pipe:.2f} "
              f"| {r['to_ours'][0]:.3g} | {r['to_ours'][1]:.3g} "
              f"| {r['to_truth'][0]:.1f} | {r['to_truth'][1]:.2f} | {r['rms']:.5f} |")
    print()
    print("start: 'scratch' = no initial pose (closed-form initialisation included), "
          "'start' = from the 1 deg / 10 mm start. Ratios are OpenCV (or ours) time / our median time. "
          "'vs our 6-DOF' compares with ours resect_6dof; dt = |t - t_ref| (artefact origin in the camera "
          "frame), dR = angle of R_ref^T R. Our times include input validation, the fit checks and the "
          "6x6 covariance; OpenCV's include the Python binding call "
          f"(a minimal cv2 call, cv2.Rodrigues of a 3-vector, takes {overhead:.2f} us here).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
