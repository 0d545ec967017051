#!/usr/bin/env python3
"""An independent chessboard renderer (not acv-sim), and acv against OpenCV SB on its scenes.

"Your renderer is not the world": acv-sim and the detector share the project's assumptions, so
this script renders boards another way, with numpy and OpenCV only, and exact truth:

- geometry: a pinhole camera (f, cx, cy) with radial distortion k1 and a board pose (tilts about
  the board's x and y axes, roll about the optical axis, distance). Every sample of an S x S
  supersampled grid (S = 8 unless stated) is mapped back exactly: pixel -> undistorted
  (fixed-point inversion of the k1 model, checked to 1e-9 px) -> board plane through the inverse
  of the true homography K [r1 r2 t] -> the printed board's texture (point-sampled: the texture's
  cells are the squares, so the edges are exact). This is what cv2.remap + cv2.warpPerspective
  with nearest-neighbour lookup of an infinitely fine print would give.
- the print: cols x rows inner corners, square (0, 0) black (the pinned convention), reflectances
  `white` / `black`, a white margin of one square or none (`edge`: printed to its edge), an
  optional bright disc ("mirror", 2.5x white, clipping) of radius `mirror_r` (0.3) square centred
  in one square.
- the world: a textured background (smoothed noise at three scales, random grey rectangles and
  lines: clutter) where the ray misses the print.
- optics: a PSF on the supersampled image (Gaussian sigma or a uniform disc of radius r, in
  output pixels), then the area average of each S x S block (the pixel's box), then an
  illumination ramp and vignetting (multiplicative), shot noise (full well 8000 e-, read noise
  8 e-, numpy default_rng(seed)), a gamma curve v' = v^gamma, 8-bit quantisation, and optional
  JPEG re-encoding (cv2.imencode, quality q).

Writes OUT/NAME.png and OUT/NAME.truth.json (the scene, the truth corners `labels` / `xy`, and
SB's result on the frame). Truth: inner corner (i, j) at board point (i + 1, j + 1) squares, projected by the same model
(forward, exact). Pixel convention: the centre of the top-left pixel is (0, 0) (OpenCV's, acv's).

Then `acv detect` (target/release/acv) and cv2.findChessboardCornersSB (EXHAUSTIVE | ACCURACY,
setRNGSeed(0), one thread) run on each frame, and the script prints one Markdown table: found,
RMS and worst corner error against the truth (2-D distance), for acv also whether its labels are
the truth's, the largest error in units of its own reported sigma_px, and every corner returned
more than 3 sigma from the truth and more than 0.3 px off ("wrong in silence" if unflagged).

    pip install opencv-python-headless
    cargo build --release --bin acv
    python3 tools/opencv/indep_render.py [--out DIR] [--only NAME,...] [--json FILE]
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import cv2
import numpy as np

# name: parameters (defaults in Scene below). Tilts in degrees; psf ("gauss", sigma px) or
# ("disc", radius px); distance given as the board's width as a fraction of the image width.
# Seed: 1000 + the scene's index unless given (kept when scenes were inserted, so that every
# scene renders as in the tables of docs/front-end.md).
SCENES = [
    ("reference-fronto", dict(psf=("gauss", 1.0), ramp=(0.0, 0.0), vignette=0.0, roll=3)),
    ("reference-tilt30", dict(tilt_x=30, tilt_y=-20, roll=5, psf=("gauss", 1.5), ramp=(0.0, 0.0), vignette=0.0)),
    ("tilt30-k1-psf1.5", dict(tilt_x=30, tilt_y=-20, roll=5, psf=("gauss", 1.5), k1=-0.12, fill=0.6)),
    ("tilt45-disc1", dict(tilt_x=-10, tilt_y=45, roll=-8, psf=("disc", 1.0), k1=-0.05, fill=0.7)),
    ("tilt60-psf0.5", dict(tilt_x=60, tilt_y=0, roll=12, psf=("gauss", 0.5), fill=0.75)),
    ("tilt55-psf2-ramp", dict(tilt_x=15, tilt_y=-55, roll=3, psf=("gauss", 2.0), ramp=(0.5, -0.3), fill=0.75)),
    ("roll-170-k1-0.2-13x12", dict(cols=13, rows=12, tilt_x=10, tilt_y=15, roll=-170, psf=("gauss", 2.0), k1=-0.20,
                                   fill=0.7)),
    ("roll180-tilt35", dict(tilt_x=35, tilt_y=10, roll=180, psf=("gauss", 1.0), k1=-0.08, fill=0.65)),
    ("lowcontrast-mirror", dict(white=0.60, black=0.30, mirror=(4, 3), psf=("gauss", 1.0), tilt_x=20, tilt_y=10,
                                roll=2, fill=0.45)),
    ("mirror-tilt40", dict(mirror=(5, 2), psf=("gauss", 1.2), tilt_x=-40, tilt_y=10, roll=-20, fill=0.7)),
    ("edge-textured-13x12", dict(cols=13, rows=12, edge=True, psf=("gauss", 1.0), tilt_x=10, tilt_y=-20, roll=4,
                                 fill=0.7)),
    ("edge-tilt40-disc2", dict(edge=True, psf=("disc", 2.0), tilt_x=40, tilt_y=5, roll=-3, k1=-0.10, fill=0.8)),
    ("jpeg30-gamma0.5", dict(jpeg=30, gamma=0.5, psf=("gauss", 0.8), tilt_x=25, tilt_y=25, roll=30, fill=0.7)),
    ("gamma2.2-vignette", dict(gamma=1 / 2.2, vignette=0.6, psf=("gauss", 1.2), tilt_x=-30, tilt_y=-15, roll=60,
                               fill=0.75)),
    ("defocus-disc3", dict(psf=("disc", 3.0), tilt_x=20, tilt_y=-30, roll=10, fill=0.8)),
    ("blur3", dict(psf=("gauss", 3.0), tilt_x=30, tilt_y=0, roll=-5, fill=0.8)),
    ("squares8px", dict(cols=9, rows=6, psf=("gauss", 0.7), tilt_x=10, tilt_y=10, roll=7, fill=0.13)),
    ("mirror-black-lowcontrast-small", dict(white=0.60, black=0.30, mirror=(4, 2), mirror_r=0.42, psf=("gauss", 1.0),
                                            tilt_x=15, tilt_y=-25, roll=-4, fill=0.35)),
    ("diag-tilt30-k1-only", dict(tilt_x=30, tilt_y=-20, roll=5, psf=("gauss", 1.5), k1=-0.12, ramp=(0.0, 0.0),
                                 vignette=0.0, fill=0.6)),
    ("diag-tilt30-light-only", dict(tilt_x=30, tilt_y=-20, roll=5, psf=("gauss", 1.5), fill=0.6)),
    ("noisy-dark", dict(seed=1017, exposure=0.25, psf=("gauss", 1.0), tilt_x=30, tilt_y=30, roll=-40, fill=0.7)),
]


class Scene:
    def __init__(self, name, seed, **kw):
        self.name, self.seed = name, seed
        self.width, self.height, self.ss = kw.pop("width", 640), kw.pop("height", 480), kw.pop("ss", 8)
        self.f = kw.pop("f", 800.0)
        self.cols, self.rows = kw.pop("cols", 9), kw.pop("rows", 6)
        self.tilt_x, self.tilt_y, self.roll = kw.pop("tilt_x", 0.0), kw.pop("tilt_y", 0.0), kw.pop("roll", 0.0)
        self.fill = kw.pop("fill", 0.7)
        self.k1 = kw.pop("k1", 0.0)
        self.psf = kw.pop("psf", ("gauss", 1.0))
        self.white, self.black = kw.pop("white", 0.85), kw.pop("black", 0.06)
        self.edge = kw.pop("edge", False)
        self.mirror = kw.pop("mirror", None)
        self.mirror_r = kw.pop("mirror_r", 0.3)
        self.ramp = kw.pop("ramp", (0.25, 0.15))
        self.vignette = kw.pop("vignette", 0.25)
        self.gamma = kw.pop("gamma", 1.0)
        self.jpeg = kw.pop("jpeg", None)
        self.exposure = kw.pop("exposure", 1.0)
        assert not kw, f"unknown scene keys {kw}"

    def params(self):
        return {k: v for k, v in vars(self).items()}


def rot(ax, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if ax == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if ax == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def geometry(sc):
    """K, the plane-to-normalised-camera matrix M = [r1 r2 t] (board points in squares, origin at
    the print's top-left square corner) and the board's centre."""
    cx, cy = (sc.width - 1) / 2.0 + 3.3, (sc.height - 1) / 2.0 - 2.1
    K = np.array([[sc.f, 0, cx], [0, sc.f, cy], [0, 0, 1.0]])
    R = rot("z", sc.roll) @ rot("x", sc.tilt_x) @ rot("y", sc.tilt_y)
    nx, ny = sc.cols + 1, sc.rows + 1  # squares
    z = sc.f * nx / (sc.fill * sc.width)  # distance in squares
    c = np.array([nx / 2.0, ny / 2.0, 0.0])
    t = np.array([0.0, 0.0, z]) - R @ c  # board centre on the axis
    M = np.column_stack([R[:, 0], R[:, 1], t])
    return K, M


def distort(sc, xn, yn):
    r2 = xn * xn + yn * yn
    s = 1.0 + sc.k1 * r2
    return xn * s, yn * s


def project(sc, K, M, u, v):
    p = M @ np.stack([u, v, np.ones_like(u)])
    xn, yn = p[0] / p[2], p[1] / p[2]
    xd, yd = distort(sc, xn, yn)
    return K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]


def truth_corners(sc, K, M):
    jj, ii = np.mgrid[0:sc.rows, 0:sc.cols]
    x, y = project(sc, K, M, ii.ravel() + 1.0, jj.ravel() + 1.0)
    return np.stack([ii.ravel(), jj.ravel()], 1), np.stack([x, y], 1)


def background(sc, rng):
    """Textured background with clutter, at the supersampled resolution."""
    w, h, S = sc.width, sc.height, sc.ss
    bg = np.zeros((h, w), np.float32)
    for scale, amp in ((40, 0.25), (10, 0.12), (2, 0.05)):
        n = rng.random((h // scale + 2, w // scale + 2)).astype(np.float32)
        bg += amp * (cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC) - 0.5)
    bg = cv2.resize(bg + 0.45, (w * S, h * S), interpolation=cv2.INTER_LINEAR)
    for _ in range(12):
        x0, y0 = int(rng.integers(0, w * S)), int(rng.integers(0, h * S))
        dx, dy = int(rng.integers(10, 120)) * S, int(rng.integers(10, 120)) * S
        cv2.rectangle(bg, (x0, y0), (x0 + dx, y0 + dy), float(rng.uniform(0.05, 0.95)), -1)
    for _ in range(8):
        p0 = (int(rng.integers(0, w * S)), int(rng.integers(0, h * S)))
        p1 = (int(rng.integers(0, w * S)), int(rng.integers(0, h * S)))
        cv2.line(bg, p0, p1, float(rng.uniform(0.0, 1.0)), int(rng.integers(1, 4)) * S)
    return np.clip(bg, 0.02, 1.0)


def board_value(sc, u, v):
    """The print's reflectance at board points (u, v) in squares; NaN off the print."""
    nx, ny = sc.cols + 1, sc.rows + 1
    m = 0.0 if sc.edge else 1.0
    a, b = np.floor(u), np.floor(v)
    val = np.where(((a + b) % 2) == 0, sc.black, sc.white)
    inside = (u >= 0) & (u < nx) & (v >= 0) & (v < ny)
    val = np.where(inside, val, sc.white)
    if sc.mirror is not None:
        ma, mb = sc.mirror
        d2 = (u - ma - 0.5) ** 2 + (v - mb - 0.5) ** 2
        val = np.where(d2 < sc.mirror_r ** 2, 2.5 * sc.white, val)
    on = (u >= -m) & (u < nx + m) & (v >= -m) & (v < ny + m)
    return np.where(on, val, np.nan)


def render(sc):
    """The 8-bit frame (uint8 H x W) and the truth."""
    rng = np.random.default_rng(sc.seed)
    K, M = geometry(sc)
    Minv = np.linalg.inv(M)
    w, h, S = sc.width, sc.height, sc.ss
    img = background(sc, rng)
    xs = (np.arange(w * S) + 0.5) / S - 0.5
    worst_inv = 0.0
    for y0 in range(0, h * S, 256):
        ys = (np.arange(y0, min(y0 + 256, h * S)) + 0.5) / S - 0.5
        X, Y = np.meshgrid(xs, ys)
        xd, yd = (X - K[0, 2]) / K[0, 0], (Y - K[1, 2]) / K[1, 1]
        xn, yn = xd.copy(), yd.copy()
        for _ in range(100 if sc.k1 else 0):
            s = 1.0 + sc.k1 * (xn * xn + yn * yn)
            xn2, yn2 = xd / s, yd / s
            step = float(np.abs(xn2 - xn).max() + np.abs(yn2 - yn).max())
            xn, yn = xn2, yn2
            if step < 1e-14:
                break
        rx, ry = distort(sc, xn, yn)
        worst_inv = max(worst_inv, float(np.abs(rx - xd).max() + np.abs(ry - yd).max()) * sc.f)
        p = np.einsum("ij,jkl->ikl", Minv, np.stack([xn, yn, np.ones_like(xn)]))
        front = p[2] > 0  # the ray meets the board's plane in front of the camera
        u, v = p[0] / p[2], p[1] / p[2]
        val = board_value(sc, u, v)
        sel = front & ~np.isnan(val)
        strip = img[y0:y0 + len(ys)]
        strip[sel] = val[sel]
    assert worst_inv < 1e-9, f"distortion inversion off by {worst_inv} px"
    kind, size = sc.psf
    if kind == "gauss":
        img = cv2.GaussianBlur(img, (0, 0), size * S, borderType=cv2.BORDER_REFLECT)
    else:
        r = size * S
        n = int(math.ceil(r))
        yy, xx = np.mgrid[-n:n + 1, -n:n + 1]
        k = (xx * xx + yy * yy <= r * r).astype(np.float32)
        img = cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)
    img = img.reshape(h, S, w, S).mean(axis=(1, 3))
    yy, xx = np.mgrid[0:h, 0:w]
    xr, yr = (xx - w / 2) / w, (yy - h / 2) / h
    illum = (1 + sc.ramp[0] * xr + sc.ramp[1] * yr) / (1 + sc.vignette * (4 * (xr * xr + yr * yr))) ** 2
    img = np.clip(img * illum * sc.exposure, 0, 1.2)
    full_well, read = 8000.0, 8.0
    e = img * full_well
    e = e + rng.normal(0, 1, e.shape) * np.sqrt(e + read * read)
    v = np.clip(e / full_well, 0, 1) ** sc.gamma
    out = np.clip(np.round(v * 255), 0, 255).astype(np.uint8)
    if sc.jpeg:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, sc.jpeg])
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    labels, xy = truth_corners(sc, K, M)
    margin = 2.0
    visible = bool(((xy[:, 0] > margin) & (xy[:, 0] < w - 1 - margin) & (xy[:, 1] > margin)
                    & (xy[:, 1] < h - 1 - margin)).all())
    # Square size in pixels near the centre, for the record.
    cxy = np.array(project(sc, K, M, np.array([(sc.cols + 1) / 2, (sc.cols + 1) / 2 + 1]),
                           np.array([(sc.rows + 1) / 2] * 2)))
    sq_px = float(np.hypot(*(cxy[:, 1] - cxy[:, 0])))
    return out, {"labels": labels.tolist(), "xy": xy.tolist(), "all_visible": visible, "square_px": sq_px}


def nearest(truth, det):
    d = ((det[:, None, :] - truth[None, :, :]) ** 2).sum(-1)
    k = d.argmin(1)
    return k, np.sqrt(d[np.arange(len(det)), k])


def run_acv(acv, path, sc, truth):
    t0 = time.perf_counter()
    p = subprocess.run([acv, "detect", path, "--board", f"{sc.cols}x{sc.rows}"], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        return {"found": False, "error": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "?", "s": dt}
    j = json.loads(p.stdout)
    cs = j["corners"]
    txy, tlab = np.array(truth["xy"]), np.array(truth["labels"])
    det = np.array([[c["x"], c["y"]] for c in cs])
    k, err = nearest(txy, det)
    labels_ok = all(c["i"] == tlab[kk][0] and c["j"] == tlab[kk][1] for c, kk in zip(cs, k))
    sig = np.array([c["sigma_px"] for c in cs])
    z = err / sig
    bad = [{"i": c["i"], "j": c["j"], "x": c["x"], "y": c["y"], "err_px": float(e), "sigma_px": c["sigma_px"],
            "flags": c["quality_flags"]} for c, e, zz in zip(cs, err, z) if zz > 3 and e > 0.3]
    return {"found": True, "count": len(cs), "of": len(txy), "labels_ok": labels_ok,
            "rms": float(np.sqrt((err ** 2).mean())), "worst": float(err.max()), "max_z": float(z.max()),
            "n_over_3sigma": int((z > 3).sum()), "flagged": j["flagged"], "trimmed": j["trimmed"],
            "gross": bad, "silent": [b for b in bad if not b["flags"]], "s": dt}


def run_sb(img, sc, truth):
    cv2.setRNGSeed(0)
    t0 = time.perf_counter()
    ok, c = cv2.findChessboardCornersSB(img, (sc.cols, sc.rows),
                                        flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    dt = time.perf_counter() - t0
    if not ok:
        return {"found": False, "s": dt}
    _, err = nearest(np.array(truth["xy"]), c.reshape(-1, 2).astype(np.float64))
    return {"found": True, "rms": float(np.sqrt((err ** 2).mean())), "worst": float(err.max()), "s": dt}


def scenes(only=None):
    out = []
    for n, (name, kw) in enumerate(SCENES):
        if only and name not in only:
            continue
        kw = dict(kw)
        out.append(Scene(name, seed=kw.pop("seed", 1000 + n), **kw))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="target/indep-render")
    ap.add_argument("--only", help="comma-separated scene names")
    ap.add_argument("--json", help="write the full results (including every far corner) here")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    acv = os.path.join(root, "target", "release", "acv")
    os.makedirs(args.out, exist_ok=True)
    only = set(args.only.split(",")) if args.only else None
    rows, results = [], []
    t_all = time.time()
    for sc in scenes(only):
        img, truth = render(sc)
        path = os.path.join(args.out, sc.name + ".png")
        cv2.imwrite(path, img)
        a = run_acv(acv, path, sc, truth)
        b = run_sb(img, sc, truth)
        with open(os.path.join(args.out, sc.name + ".truth.json"), "w") as fh:
            json.dump({"scene": sc.params(), **truth, "sb": {k: v for k, v in b.items() if k != "s"}}, fh)
        results.append({"scene": sc.params(), "truth_square_px": truth["square_px"], "acv": a, "sb": b})
        psf = f"{sc.psf[0]} {sc.psf[1]}"
        if a["found"]:
            silent = len(a["silent"])
            acv_cols = (f"{a['count']}/{a['of']} | {'yes' if a['labels_ok'] else '**no**'} | {a['rms']:.3f} | "
                        f"{a['worst']:.3f} | {a['max_z']:.1f} | {a['n_over_3sigma']} ({a['flagged']} flagged) | "
                        f"{'**' + str(silent) + '**' if silent else 0}")
        else:
            acv_cols = f"**refused**: `{a['error'][:60]}` | | | | | | "
        sb_cols = f"{b['rms']:.3f} | {b['worst']:.3f}" if b["found"] else "not found | "
        rows.append(f"| `{sc.name}` | {truth['square_px']:.0f} | {psf} | {acv_cols} | {sb_cols} |")
        print(f"{sc.name}: acv {json.dumps({k: v for k, v in a.items() if k not in ('gross', 'silent')})} "
              f"sb {json.dumps(b)}", file=sys.stderr, flush=True)
        for g in a.get("gross", []):
            print(f"  far corner {g}", file=sys.stderr)
    print(f"OpenCV {cv2.__version__}; {len(rows)} scenes in {time.time() - t_all:.0f} s\n")
    print("| scene | square px | PSF | acv corners | labels = truth | acv RMS px | acv worst px | worst / sigma "
          "| > 3 sigma | > 3 sigma and > 0.3 px, unflagged | SB RMS px | SB worst px |")
    print("|---|---:|---|---|---|---:|---:|---:|---|---|---:|---:|")
    print("\n".join(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
