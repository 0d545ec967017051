#!/usr/bin/env python3
"""Chessboard detection speed: acv against OpenCV findChessboardCornersSB on the same frames, in
the same run (issue 10 item 6: goal <= 10 ms per 2448x2048 8-bit frame and <= 3 ms at 640x480,
one core).

Frames (8-bit grey):
- `acv-sim 2448x2048`: the criterion benchmark's frame (9x6 board at 5 m, 87 px squares), written
  by `cargo run --release -p acv-sim --example detect_profile -- FILE.pgm 0`;
- `indep 2448x2048` and `indep 640x480`: boards from tools/opencv/indep_render.py (not acv-sim;
  supersampling 2 at the large size), tilted 30 deg / -20 deg, Gaussian PSF 1.2 px;
- real 640x480 photographs: the first three of `boofcv_sony_dsc_hx5v_640x480` (6x4) and of
  `real-chessboards` (7x7) in ../shared/data/ (when present).

acv: `target/release/examples/detect_speed` (detection only, the frame decoded once, N runs on one
thread: best and median; built with `cargo build --release -p acv-sim --example detect_speed
--example detect_profile` when missing). OpenCV: cv2.setNumThreads(1), setRNGSeed(0) before each call, SB with
EXHAUSTIVE | ACCURACY and with the default flags (best of a few runs). The load average of the
machine is printed with the table: on a shared machine the best-of-N times are the ones to read.

    pip install opencv-python-headless
    python3 tools/opencv/chessboard_speed.py [--reps N] [--out DIR] [--callgrind]   # from the repository root

With --callgrind the acv instructions per detection are counted under valgrind (the run with two
detections minus the run with one): the number to compare across machines and loads.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import cv2

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import indep_render  # noqa: E402


def instructions(exe, args, out_dir):
    """Instructions of one detection under callgrind (load-independent): the run with 2
    detections minus the run with 1."""
    n = []
    for reps in (1, 2):
        f = os.path.join(out_dir, f"callgrind.{reps}")
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={f}", exe, "--reps", str(reps), *args],
                       check=True, capture_output=True)
        with open(f) as fh:
            n.append(next(int(line.split()[1]) for line in fh if line.startswith(("summary:", "totals:"))))
    return n[1] - n[0]


def sb_times(img, pattern, flags, reps):
    ts, ok = [], False
    for _ in range(reps):
        cv2.setRNGSeed(0)
        t0 = time.perf_counter()
        ok, _ = cv2.findChessboardCornersSB(img, pattern, flags=flags)
        ts.append(time.perf_counter() - t0)
    return bool(ok), 1e3 * min(ts), 1e3 * statistics.median(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=21, help="acv runs per frame")
    ap.add_argument("--sb-reps", type=int, default=3, help="OpenCV runs per frame and flag set")
    ap.add_argument("--out", default="target/chessboard-speed")
    ap.add_argument("--callgrind", action="store_true", help="also count acv's instructions per detection")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    ex = os.path.join(root, "target", "release", "examples")
    os.makedirs(args.out, exist_ok=True)
    if not all(os.path.exists(os.path.join(ex, e)) for e in ("detect_speed", "detect_profile")):
        subprocess.run(["cargo", "build", "--release", "-p", "acv-sim", "--example", "detect_speed", "--example",
                        "detect_profile"], cwd=root, check=True)
    frames = []  # (label, path, (cols, rows))
    sim = os.path.join(args.out, "acv-sim-2448x2048.pgm")
    if not os.path.exists(sim):
        subprocess.run([os.path.join(ex, "detect_profile"), sim, "0"], check=True, capture_output=True)
    frames.append(("acv-sim 2448x2048, 9x6, 87 px squares", sim, (9, 6)))
    for w, h, ss in ((2448, 2048, 2), (640, 480, 8)):
        sc = indep_render.Scene(f"speed-{w}x{h}", seed=7, width=w, height=h, ss=ss, f=1.25 * w, tilt_x=30,
                                tilt_y=-20, roll=5, psf=("gauss", 1.2), fill=0.6)
        path = os.path.join(args.out, f"indep-{w}x{h}.png")
        if not os.path.exists(path):
            img, truth = indep_render.render(sc)
            cv2.imwrite(path, img)
        frames.append((f"indep {w}x{h}, 9x6, tilted", path, (9, 6)))
    data = os.path.join(root, "..", "shared", "data")
    for name, pattern in (("boofcv_sony_dsc_hx5v_640x480", (6, 4)), ("real-chessboards", (7, 7))):
        d = os.path.join(data, name)
        if os.path.isdir(d):
            for f in sorted(x for x in os.listdir(d) if x.lower().endswith(".jpg"))[:3]:
                frames.append((f"real {name} {f}", os.path.join(d, f), pattern))
    load0 = os.getloadavg()
    rows = []
    for label, path, (cols, rows_) in frames:
        out = subprocess.run([os.path.join(ex, "detect_speed"), "--reps", str(args.reps), f"{cols}x{rows_}", path],
                             capture_output=True, text=True, check=True).stdout
        a = json.loads(out)
        g = cv2.imread(path, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        ea = sb_times(g, (cols, rows_), cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY, args.sb_reps)
        de = sb_times(g, (cols, rows_), 0, args.sb_reps)
        mi = ""
        if args.callgrind:
            mi = f"{instructions(os.path.join(ex, 'detect_speed'), [f'{cols}x{rows_}', path], args.out) / 1e6:.1f}"
        goal = 10.0 if g.shape[1] >= 2000 else 3.0 if g.shape[1] <= 640 else None
        verdict = "" if goal is None else ("met" if a["ms_min"] <= goal else "**missed**")
        found = "yes" if a["found"] else f"no ({(a['error'] or '').split(' ')[0]})"
        rows.append(f"| {label} | {found} | {a['ms_min']:.2f} | {a['ms_median']:.2f} | {mi} | {goal or ''} {verdict} "
                    f"| {'yes' if ea[0] else 'no'} | {ea[1]:.0f} | {'yes' if de[0] else 'no'} | {de[1]:.0f} |")
        print(rows[-1], file=sys.stderr, flush=True)
    load1 = os.getloadavg()
    print(f"OpenCV {cv2.__version__}, one thread; acv best / median of {args.reps}, SB best of {args.sb_reps}; "
          f"load average (1 min) {load0[0]:.1f} -> {load1[0]:.1f} on {os.cpu_count()} cores\n")
    print("| frame | acv found | acv best ms | acv median ms | acv M instructions | goal ms | SB E\\|A found | SB E\\|A ms "
          "| SB default found | SB default ms |")
    print("|---|---|---:|---:|---:|---|---|---:|---|---:|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
