#!/usr/bin/env python3
"""acv against OpenCV SB on every real set in ../shared/data/, in one run (docs/front-end.md, README).

Per set: boards found by acv (`acv_core::chessboard::detect`, timed by the release example
`detect_speed`: read once, detection only, best of 3, one thread) and by `findChessboardCornersSB`
with EXHAUSTIVE | ACCURACY ("SB E|A": its corners from tests/data/real_sets/sb_corners.json, which
tools/opencv/real_sets.py writes with cv2.setRNGSeed(0) before each call on the image read with
IMREAD_GRAYSCALE | IMREAD_IGNORE_ORIENTATION, the pixels acv reads; `--rerun-sb` recomputes them
here), the median time per frame of acv on every image and of SB E|A and SB with the default flags
on the first `--sb-sample` images of the set (cv2.setNumThreads(1); SB E|A takes seconds per large
image), and four calibration RMS values in the same lens model (k3 fixed at 0; OpenCV
calibrateCamera with CALIB_FIX_K3):

- `acv calibrate camera` (acv's corners, acv-calib's bundle, its outlier test on),
- OpenCV calibrateCamera on SB's corners (every view SB finds),
- OpenCV calibrateCamera on acv's corners and on SB's corners over the views both find (same
  solver, same views: the detectors alone differ).

    pip install opencv-python-headless
    cargo build --release --bin acv && cargo build --release -p acv-sim --example detect_speed
    python3 tools/opencv/real_sets_table.py [--json OUT.json]     # from the repository root
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import cv2
import numpy as np

SETS = {
    "real-chessboards": (7, 7),
    "galaxy_s8_phone_4032x2268": (9, 6),
    "photonvision_gloworm_1920x1080": (8, 6),
    "boofcv_sony_dsc_hx5v_640x480": (6, 4),
    "boofcv_fisheye_chessboard_640x720": (6, 4),
}
SB_FLAGS = {"SB E|A": cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY, "SB default": 0}


def sb(path, pattern, flags):
    g = cv2.imread(path, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
    cv2.setRNGSeed(0)
    t0 = time.perf_counter()
    ok, c = cv2.findChessboardCornersSB(g, pattern, flags=flags)
    dt = time.perf_counter() - t0
    return (c.reshape(-1, 2).astype(np.float32) if ok else None), dt, g.shape[::-1]


def calibrate(views, size):
    """OpenCV calibrateCamera (CALIB_FIX_K3) on [(object points, image points)], RMS px."""
    if len(views) < 3:
        return None
    obj = [v[0].astype(np.float32) for v in views]
    img = [v[1].reshape(-1, 1, 2).astype(np.float32) for v in views]
    rms, *_ = cv2.calibrateCamera(obj, img, size, None, None, flags=cv2.CALIB_FIX_K3)
    return rms


def sb_object(cols, rows):
    return np.array([[i, j, 0.0] for j in range(rows) for i in range(cols)], np.float32)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", help="also write the raw results here")
    ap.add_argument("--sb-sample", type=int, default=3, help="images per set SB is timed on")
    ap.add_argument("--rerun-sb", action="store_true", help="run SB E|A on every image instead of reading "
                    "tests/data/real_sets/sb_corners.json")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    acv = os.path.join(root, "target", "release", "acv")
    speed = os.path.join(root, "target", "release", "examples", "detect_speed")
    data = os.path.join(root, "..", "shared", "data")
    load0 = os.getloadavg()[0]
    res = {}
    for name, (cols, rows) in SETS.items():
        d = os.path.join(data, name)
        if not os.path.isdir(d):
            sys.exit(f"{d} is missing")
        files = sorted(os.path.join(d, f) for f in os.listdir(d)
                       if f.lower().endswith((".jpg", ".jpeg", ".tif", ".tiff", ".png")))
        out = subprocess.run([speed, "--reps", "3", "--corners", f"{cols}x{rows}", *files],
                             capture_output=True, text=True, check=True).stdout
        acv_det = {j["file"]: j for j in map(json.loads, out.splitlines())}
        r = {"pattern": [cols, rows], "n": len(files), "acv_found": sum(j["found"] for j in acv_det.values()),
             "acv_ms": statistics.median(j["ms_min"] for j in acv_det.values()),
             "acv_refusals": sorted({j["error"].split("(")[0].split(" ")[0] for j in acv_det.values() if not j["found"]})}
        ref = json.load(open(os.path.join(root, "tests", "data", "real_sets", "sb_corners.json")))
        sbv = {}
        for f in files:
            if args.rerun_sb:
                c, _, _ = sb(f, (cols, rows), SB_FLAGS["SB E|A"])
            else:
                e = ref["sets"][name]["images"][os.path.basename(f)]
                c = np.array(e["corners"], np.float32) if e["found"] else None
            if c is not None:
                sbv[f] = c
        size = cv2.imread(files[0], cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION).shape[::-1]
        r["SB E|A"] = {"found": len(sbv)}
        r["SB default"] = {}
        for label, flags in SB_FLAGS.items():
            times, found = [], 0
            for f in files[:args.sb_sample]:
                c, dt, _ = sb(f, (cols, rows), flags)
                times.append(dt)
                found += c is not None
            r[label]["ms"] = 1e3 * statistics.median(times)
            r[label]["sample_found"] = found
            print(f"{name}: {label} {found}/{len(times)} of the sample, {r[label]['ms']:.0f} ms/frame",
                  file=sys.stderr, flush=True)
        # Calibrations.
        cal = subprocess.run([acv, "calibrate", "camera", "--board", f"{cols}x{rows}", "--square-mm", "1",
                              "--fix-k3", "--json", *files], capture_output=True, text=True)
        r["acv_calib_rms"] = json.loads(cal.stdout)["rms_px"] if cal.returncode == 0 else None
        r["acv_calib_views"] = len(json.loads(cal.stdout)["views_used"]) if cal.returncode == 0 else 0
        r["cv_on_sb_rms"] = calibrate([(sb_object(cols, rows), c) for c in sbv.values()], size)
        both = [f for f in files if acv_det[f]["found"] and f in sbv]
        acv_views = [(np.array([[c[0], c[1], 0.0] for c in acv_det[f]["corners"]]),
                      np.array([[c[2], c[3]] for c in acv_det[f]["corners"]])) for f in both]
        r["both"] = len(both)
        r["cv_on_acv_both_rms"] = calibrate(acv_views, size)
        r["cv_on_sb_both_rms"] = calibrate([(sb_object(cols, rows), sbv[f]) for f in both], size)
        res[name] = r
        print(f"{name}: {json.dumps(r)}", file=sys.stderr, flush=True)
    load1 = os.getloadavg()[0]
    f3 = lambda v: "—" if v is None else f"{v:.3f}"
    print(f"OpenCV {cv2.__version__}, one thread; load average {load0:.1f} -> {load1:.1f} (2 cores)\n")
    print("| set | pattern | acv finds | SB E\\|A finds | calib RMS px: acv calibrate camera (views) "
          "| OpenCV on SB E\\|A corners (views) | same views: OpenCV on acv / on SB corners (views) "
          "| ms/frame acv | SB E\\|A | SB default (found in sample) | acv refusals |")
    print("|---|---|---|---|---|---|---|---:|---:|---:|---|")
    for name, r in res.items():
        n = r["n"]
        print(f"| `{name}` | {r['pattern'][0]}x{r['pattern'][1]} | {r['acv_found']}/{n} | {r['SB E|A']['found']}/{n} "
              f"| {f3(r['acv_calib_rms'])} ({r['acv_calib_views']}) "
              f"| {f3(r['cv_on_sb_rms'])} ({r['SB E|A']['found']}) | {f3(r['cv_on_acv_both_rms'])} / "
              f"{f3(r['cv_on_sb_both_rms'])} ({r['both']}) | {r['acv_ms']:.1f} | {r['SB E|A']['ms']:.0f} "
              f"| {r['SB default']['ms']:.0f} ({r['SB default']['sample_found']}/{min(n, args.sb_sample)}) "
              f"| {', '.join(r['acv_refusals']) or '—'} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"opencv": cv2.__version__, "load": [load0, load1], "sets": res}, fh, indent=1)


if __name__ == "__main__":
    main()
