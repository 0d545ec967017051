#!/usr/bin/env bash
# ACVISION vs OpenCV solvePnP on the paper's scenario: installs opencv-python-headless (and
# numpy) with pip if missing, then runs tools/opencv/opencv_pnp.py, which builds and runs
# `cargo run --release --example time_resect` and times OpenCV in the same run.
# Usage: tools/opencv/pnp.sh [--batches N] [--batch-ms F]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if ! "$PY" -c 'import cv2, numpy' 2>/dev/null; then
    "$PY" -m pip install --quiet opencv-python-headless numpy
fi
exec "$PY" tools/opencv/opencv_pnp.py "$@"
