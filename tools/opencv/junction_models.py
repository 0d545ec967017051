#!/usr/bin/env python3
"""Which junction model removes the corner bias on the independent renderer's frames (numpy only).

Fits three intensity models of a blurred X-junction, by Levenberg-Marquardt in float64 with a
central-difference Jacobian, on the same pixels as acv's refiner (a square window of half-width
0.45 x the shorter lattice step, 3..40 px, and in it the band of 4 s + 2 px around either edge,
re-selected with the fitted blur; the start is the truth + (0.3, -0.2) px with the truth's lattice
directions), and prints per scene the RMS and worst error against the truth, the median sigma
(covariance x residual variance, per coordinate) and the corners beyond 3 sigma:

- add:   m + g.(p - p0) + a E1 E2                    (acv's model until 2026-12-22)
- add+h: m + g.(p - p0) + a (1 + h.(p - p0)) E1 E2   (plus a gradient of the contrast)
- mult:  (1 + g.(p - p0)) (m + a E1 E2)              (the light multiplies mean and contrast)

E_k = erf(d_k / (s sqrt 2)). Frames and truth from tools/opencv/indep_render.py (--out DIR):

    python3 tools/opencv/indep_render.py --only blur3,diag-tilt30-light-only --out /tmp/ir
    python3 tools/opencv/junction_models.py /tmp/ir blur3,diag-tilt30-light-only add,add+h,mult [STRIDE]

(STRIDE: every STRIDE-th corner only.) About 1 s of CPU per corner and model.
"""
import json
import math
import sys

import cv2
import numpy as np

_erf = np.frompyfunc(math.erf, 1, 1)


def E(z):
    return _erf(z / np.sqrt(2)).astype(float)


NPAR = {"add": 9, "add+h": 11, "mult": 9}


def model(p, X, Y, x0, y0, kind):
    cx, cy, t1, t2, s, m, a, gx, gy = p[:9]
    d1 = -np.sin(t1) * (X - cx) + np.cos(t1) * (Y - cy)
    d2 = -np.sin(t2) * (X - cx) + np.cos(t2) * (Y - cy)
    e = E(d1 / s) * E(d2 / s)
    dx, dy = X - x0, Y - y0
    if kind == "add":
        return m + gx * dx + gy * dy + a * e
    if kind == "add+h":
        return m + gx * dx + gy * dy + a * e * (1 + p[9] * dx + p[10] * dy)
    return (1 + gx * dx + gy * dy) * (m + a * e)


def fit(img, start, half, kind, iters=30):
    p = np.array(start + [0.0] * (NPAR[kind] - 9), float)
    for rnd in range(3):
        x0, y0 = round(p[0]), round(p[1])
        ys, xs = np.mgrid[y0 - half:y0 + half + 1, x0 - half:x0 + half + 1]
        band = min(max(4 * p[4] + 2, 4), half)
        d1 = -np.sin(p[2]) * (xs - p[0]) + np.cos(p[2]) * (ys - p[1])
        d2 = -np.sin(p[3]) * (xs - p[0]) + np.cos(p[3]) * (ys - p[1])
        sel = (np.abs(d1) <= band) | (np.abs(d2) <= band)
        X, Y = xs[sel].astype(float), ys[sel].astype(float)
        obs = img[Y.astype(int), X.astype(int)].astype(float)
        if rnd == 0:
            e = E(d1[sel] / p[4]) * E(d2[sel] / p[4])
            p[5], p[6] = np.linalg.lstsq(np.stack([np.ones_like(X), e], 1), obs, rcond=None)[0]
        lam = 1e-3

        def f(q):
            return model(q, X, Y, x0, y0, kind) - obs

        r = f(p)
        c = r @ r
        for _ in range(iters):
            J = np.empty((len(X), len(p)))
            for k in range(len(p)):
                h = 1e-7 if k >= 7 else 1e-6 * max(1, abs(p[k]))
                q1, q2 = p.copy(), p.copy()
                q1[k] += h
                q2[k] -= h
                J[:, k] = (f(q1) - f(q2)) / (2 * h)
            H, g = J.T @ J, J.T @ r
            while True:
                step = -np.linalg.solve(H + lam * np.diag(np.diag(H)), g)
                q = p + step
                rq = f(q)
                if rq @ rq < c:
                    p, r, c = q, rq, rq @ rq
                    lam = max(lam / 3, 1e-9)
                    break
                lam *= 4
                if lam > 1e8:
                    break
            if max(abs(step[0]), abs(step[1])) < 1e-7:
                break
    cov = np.linalg.inv(H) * (c / (len(X) - len(p)))
    return p, math.sqrt(0.5 * (cov[0, 0] + cov[1, 1]))


def run(d, name, kinds, stride=1):
    img = cv2.imread(f"{d}/{name}.png", cv2.IMREAD_GRAYSCALE).astype(float)
    T = json.load(open(f"{d}/{name}.truth.json"))
    lab = {tuple(l): np.array(xy) for l, xy in zip(T["labels"], T["xy"])}
    res = {k: [] for k in kinds}
    for (i, j) in sorted(lab)[::stride]:
        c = lab[(i, j)]

        def nb(di, dj):
            a, b = lab.get((i + di, j + dj)), lab.get((i - di, j - dj))
            if a is not None and b is not None:
                return (a - b) / 2
            return a - c if a is not None else c - b

        ai, aj = nb(1, 0), nb(0, 1)
        half = int(np.clip(int(0.45 * min(np.hypot(*ai), np.hypot(*aj))), 3, 40))
        start = [c[0] + 0.3, c[1] - 0.2, math.atan2(ai[1], ai[0]), math.atan2(aj[1], aj[0]), 1.0, 0, 0, 0, 0]
        for k in kinds:
            p, sig = fit(img, start, half, k)
            err = math.hypot(p[0] - c[0], p[1] - c[1])
            res[k].append((err, sig, err / sig))
    for k in kinds:
        a = np.array(res[k])
        print(f"{name:28s} {k:6s} RMS {np.sqrt((a[:, 0] ** 2).mean()):.4f} worst {a[:, 0].max():.4f} px, "
              f"median sigma {np.median(a[:, 1]):.4f} px, worst/sigma {a[:, 2].max():.1f}, "
              f"> 3 sigma {(a[:, 2] > 3).sum()}/{len(a)}", flush=True)


if __name__ == "__main__":
    stride = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    for n in sys.argv[2].split(","):
        run(sys.argv[1], n, sys.argv[3].split(","), stride)
