//! The chessboard renderer: exact area integration of the PSF-blurred, projected (with
//! distortion) board by Green's theorem along the board's edges. See the crate documentation
//! for the method and its error budget.

use acv_core::camera::Intrinsics;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use rayon::prelude::*;

use crate::kernel::{PixelKernel, gauss_legendre};
use crate::scene::{BoardScene, Vignetting};
use crate::{Image, SimError};

/// Longest image length of one edge piece, px.
const PIECE_PX: f64 = 8.0;
/// Tile side for the fast classification, px.
const TILE: usize = 16;
/// Panel width in the transition zones, in PSF sigmas (see the convergence test).
pub(crate) const PANEL_SIGMAS: f64 = 1.0;
/// Gauss–Legendre points per panel.
const GL_POINTS: usize = 8;
/// From this PSF sigma (px) on, every piece carries fixed quadrature nodes (shared by all
/// pixels); below it, each pixel splits the pieces at its own kinks.
pub(crate) const SIGMA_FIXED: f64 = 0.2;
/// Fixed-node panel length (largest of |Δu|, |Δv|), in PSF sigmas.
pub(crate) const FIXED_PANEL_SIGMAS: f64 = 2.5;

/// How the edge integrals are evaluated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Quadrature {
    /// Per pixel: split at the pixel's kinks and zone levels, Gauss–Legendre per panel.
    Adaptive {
        /// Panel width in the transition zones, sigmas.
        panel_sigmas: f64,
        /// Points per panel.
        gl_points: usize,
    },
    /// Per piece: fixed panels of at most this many sigmas in `u` and `v`, shared by all
    /// pixels.
    Fixed {
        /// Panel length, sigmas.
        panel_sigmas: f64,
        /// Points per panel.
        gl_points: usize,
    },
}

/// A fixed quadrature node: image point and weight `w_GL · dv`.
#[derive(Clone, Copy, Debug)]
struct Node {
    u: f64,
    v: f64,
    w: f64,
}

/// A weighted rectangle of the board decomposition: the ideal image is
/// `background + Σ w · 1[rect]` (artefact-frame rectangle `[x0, x1] × [y0, y1]`, mm).
#[derive(Clone, Copy, Debug)]
struct WRect {
    r: [f64; 4],
    w: f64,
}

fn intersect(a: &[f64; 4], b: &[f64; 4]) -> Option<[f64; 4]> {
    let r = [a[0].max(b[0]), a[1].min(b[1]), a[2].max(b[2]), a[3].min(b[3])];
    if r[0] < r[1] && r[2] < r[3] { Some(r) } else { None }
}

/// Paint `m` with `level` over the decomposition (inclusion–exclusion keeps it a sum of
/// rectangles).
fn overwrite(v: &mut Vec<WRect>, m: [f64; 4], level: f64, bg: f64) {
    if !(m[0] < m[1] && m[2] < m[3]) {
        return;
    }
    let n = v.len();
    for k in 0..n {
        if let Some(ix) = intersect(&v[k].r, &m) {
            let w = -v[k].w;
            v.push(WRect { r: ix, w });
        }
    }
    v.push(WRect { r: m, w: level - bg });
}

fn decompose(scene: &BoardScene) -> Vec<WRect> {
    let b = &scene.board;
    let bg = scene.background;
    let mut v = vec![WRect {
        r: b.plate_mm(),
        w: b.white - bg,
    }];
    for q in 0..=b.rows as i64 {
        for p in 0..=b.cols as i64 {
            if (p + q) % 2 == 0 {
                v.push(WRect {
                    r: [b.line_x(p - 1), b.line_x(p), b.line_y(q - 1), b.line_y(q)],
                    w: b.black - b.white,
                });
            }
        }
    }
    if let Some(p) = scene.mirror.as_ref().and_then(|m| m.patch.as_ref()) {
        overwrite(&mut v, p.rect(), p.reflectance, bg);
    }
    for o in &scene.occluders {
        overwrite(&mut v, o.rect(), o.reflectance, bg);
    }
    v.retain(|r| r.w != 0.0);
    v
}

/// A short piece of a projected edge, `t ∈ [ta, tb]`, with its end points and a bounding box
/// `[xmin, xmax, ymin, ymax]` that contains the exact curve.
#[derive(Clone, Copy, Debug)]
struct Piece {
    ta: f64,
    tb: f64,
    qa: [f64; 2],
    qb: [f64; 2],
    bb: [f64; 4],
    n0: usize,
    n1: usize,
}

/// A straight artefact edge `X_c(t) = c0 + t·cd`, `t ∈ [0, 1]`, and its pieces.
#[derive(Clone, Debug)]
struct Edge {
    c0: Vec3,
    cd: Vec3,
    pieces: Vec<Piece>,
}

#[derive(Clone, Debug)]
struct RectGeom {
    w: f64,
    sign: f64,
    board: [f64; 4],
    bb: [f64; 4],
    edges: Vec<Edge>,
}

/// The result of integrating the pixel response over a region: the mass and its first moments
/// `(∫K, ∫(x−u)K, ∫(y−v)K)`.
type Moments = [f64; 3];

/// Everything the per-pixel integration needs, built once per frame.
pub(crate) struct BoardRenderer {
    intr: Intrinsics,
    pose: Pose,
    kern: PixelKernel,
    rects: Vec<RectGeom>,
    gl_x: Vec<f64>,
    gl_w: Vec<f64>,
    fixed: Option<f64>,
    nodes: Vec<Node>,
    moments: bool,
    exact_tol: f64,
    width: usize,
    height: usize,
    /// Position of the output grid's first pixel centre in the camera's pixel coordinates
    /// (0 for the camera's own grid; sub-pixel offsets for the defocus disc).
    ox: f64,
    oy: f64,
}

impl BoardRenderer {
    pub(crate) fn new(scene: &BoardScene) -> Result<Self, SimError> {
        let q = if scene.blur.sigma() >= SIGMA_FIXED {
            Quadrature::Fixed {
                panel_sigmas: FIXED_PANEL_SIGMAS,
                gl_points: GL_POINTS,
            }
        } else {
            Quadrature::Adaptive {
                panel_sigmas: PANEL_SIGMAS,
                gl_points: GL_POINTS,
            }
        };
        Self::with_quadrature(scene, q)
    }

    /// Renderer with a given quadrature (for the convergence tests).
    pub(crate) fn with_quadrature(scene: &BoardScene, q: Quadrature) -> Result<Self, SimError> {
        scene.validate()?;
        let intr = scene.camera.intrinsics;
        let pose = scene.pose.pose();
        let (panel_sigmas, gl_points, fixed) = match q {
            Quadrature::Adaptive {
                panel_sigmas,
                gl_points,
            } => (panel_sigmas, gl_points, None),
            Quadrature::Fixed {
                panel_sigmas,
                gl_points,
            } => {
                if !(scene.blur.sigma() > 0.0) {
                    return Err(SimError::Invalid("fixed quadrature needs a PSF sigma > 0"));
                }
                (PANEL_SIGMAS, gl_points, Some(panel_sigmas * scene.blur.sigma()))
            }
        };
        let kern = PixelKernel::new(scene.blur.sigma(), panel_sigmas);
        let (gl_x, gl_w) = gauss_legendre(gl_points);
        let mut me = BoardRenderer {
            fixed,
            nodes: Vec::new(),
            intr,
            pose,
            exact_tol: if kern.sigma() < 0.05 { 1e-11 } else { 1e-3 },
            kern,
            rects: Vec::new(),
            gl_x,
            gl_w,
            moments: !scene.vignetting.is_none(),
            width: scene.camera.width as usize,
            height: scene.camera.height as usize,
            ox: 0.0,
            oy: 0.0,
        };
        for wr in decompose(scene) {
            if let Some(mut g) = me.build_rect(&wr)? {
                if let Some(len) = me.fixed {
                    me.add_nodes(&mut g, len);
                }
                me.rects.push(g);
            }
        }
        Ok(me)
    }

    /// Fixed quadrature nodes for every piece of a rectangle (appended to `self.nodes`).
    fn add_nodes(&mut self, g: &mut RectGeom, panel_px: f64) {
        for e in g.edges.iter_mut() {
            let mut pieces = std::mem::take(&mut e.pieces);
            for p in pieces.iter_mut() {
                let ext = (p.qb[0] - p.qa[0]).abs().max((p.qb[1] - p.qa[1]).abs());
                let n = ((ext / panel_px).ceil() as usize).max(1);
                p.n0 = self.nodes.len();
                for i in 0..n {
                    let t0 = p.ta + (p.tb - p.ta) * i as f64 / n as f64;
                    let t1 = p.ta + (p.tb - p.ta) * (i + 1) as f64 / n as f64;
                    let (h, c) = (0.5 * (t1 - t0), 0.5 * (t1 + t0));
                    for j in 0..self.gl_x.len() {
                        let (q, dq) = self.eval(e, c + h * self.gl_x[j]);
                        let w = self.gl_w[j] * h * dq[1];
                        self.nodes.push(Node { u: q[0], v: q[1], w });
                    }
                }
                p.n1 = self.nodes.len();
            }
            e.pieces = pieces;
        }
    }

    fn build_rect(&self, wr: &WRect) -> Result<Option<RectGeom>, SimError> {
        let [x0, x1, y0, y1] = wr.r;
        let corners = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
        let cam: Vec<Vec3> = corners
            .iter()
            .map(|c| self.pose.transform(&Vec3::new(c[0], c[1], 0.0)))
            .collect();
        if cam.iter().any(|p| !(p.z > 1e-6)) {
            return Err(SimError::BehindCamera);
        }
        let img: Vec<[f64; 2]> = cam.iter().map(|p| self.project(p)).collect();
        // Orientation of the image quadrilateral (shoelace of ∮ u dv).
        let mut area = 0.0;
        for k in 0..4 {
            let (a, b) = (img[k], img[(k + 1) % 4]);
            area += 0.5 * (a[0] + b[0]) * (b[1] - a[1]);
        }
        if area.abs() < 1e-12 {
            return Ok(None);
        }
        let mut edges = Vec::with_capacity(4);
        let mut bb = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
        for k in 0..4 {
            let c0 = cam[k];
            let cd = cam[(k + 1) % 4] - cam[k];
            let mut e = Edge {
                c0,
                cd,
                pieces: Vec::new(),
            };
            // Image length from a polyline of 32 chords.
            let mut len = 0.0;
            let mut prev = img[k];
            for i in 1..=32 {
                let q = self.eval(&e, i as f64 / 32.0).0;
                len += ((q[0] - prev[0]).powi(2) + (q[1] - prev[1]).powi(2)).sqrt();
                prev = q;
            }
            let n = ((len / PIECE_PX).ceil() as usize).clamp(1, 1 << 20);
            let mut qa = img[k];
            for i in 0..n {
                let ta = i as f64 / n as f64;
                let tb = (i + 1) as f64 / n as f64;
                let qb = if i + 1 == n {
                    img[(k + 1) % 4]
                } else {
                    self.eval(&e, tb).0
                };
                let mut pb = [qa[0].min(qb[0]), qa[0].max(qb[0]), qa[1].min(qb[1]), qa[1].max(qb[1])];
                // Deviation of the curve from its chord, sampled, doubled as a safety margin.
                let (dx, dy) = (qb[0] - qa[0], qb[1] - qa[1]);
                let l = (dx * dx + dy * dy).sqrt().max(1e-300);
                let mut dev: f64 = 0.0;
                for f in [0.25, 0.5, 0.75] {
                    let q = self.eval(&e, ta + f * (tb - ta)).0;
                    dev = dev.max(((q[0] - qa[0]) * dy - (q[1] - qa[1]) * dx).abs() / l);
                    pb = [pb[0].min(q[0]), pb[1].max(q[0]), pb[2].min(q[1]), pb[3].max(q[1])];
                }
                let pad = 2.0 * dev + 1e-9 * (1.0 + qa[0].abs() + qa[1].abs());
                let pb = [pb[0] - pad, pb[1] + pad, pb[2] - pad, pb[3] + pad];
                bb = [bb[0].min(pb[0]), bb[1].max(pb[1]), bb[2].min(pb[2]), bb[3].max(pb[3])];
                e.pieces.push(Piece {
                    ta,
                    tb,
                    qa,
                    qb,
                    bb: pb,
                    n0: 0,
                    n1: 0,
                });
                qa = qb;
            }
            edges.push(e);
        }
        Ok(Some(RectGeom {
            w: wr.w,
            sign: area.signum(),
            board: wr.r,
            bb,
            edges,
        }))
    }

    #[inline]
    fn project(&self, p: &Vec3) -> [f64; 2] {
        let q = self.intr.project(p).expect("point in front of the camera");
        [q.x, q.y]
    }

    /// Image point of the edge at `t` and its derivative `d(u, v)/dt`.
    #[inline]
    fn eval(&self, e: &Edge, t: f64) -> ([f64; 2], [f64; 2]) {
        let p = e.c0 + e.cd * t;
        let (uv, j) = self
            .intr
            .project_with_jacobian(&p)
            .expect("point in front of the camera");
        let d = j * e.cd;
        ([uv.x, uv.y], [d.x, d.y])
    }

    /// Parameter where coordinate `axis` of the piece's curve equals `target` (the end values
    /// bracket it): Newton from the chord estimate, safeguarded by bisection.
    fn root(&self, e: &Edge, p: &Piece, axis: usize, target: f64, tol: f64) -> (f64, [f64; 2]) {
        let fa = p.qa[axis] - target;
        let fb = p.qb[axis] - target;
        let (mut lo, mut hi) = (p.ta, p.tb);
        let mut t = p.ta + (p.tb - p.ta) * fa / (fa - fb);
        let mut q = [0.0; 2];
        for _ in 0..30 {
            let (qq, dq) = self.eval(e, t);
            q = qq;
            let f = q[axis] - target;
            if f.abs() <= tol {
                break;
            }
            if (f > 0.0) == (fa > 0.0) {
                lo = t;
            } else {
                hi = t;
            }
            let tn = t - f / dq[axis];
            t = if tn > lo && tn < hi && tn.is_finite() {
                tn
            } else {
                0.5 * (lo + hi)
            };
            if hi - lo < 1e-15 {
                q = self.eval(e, t).0;
                break;
            }
        }
        (t, q)
    }

    /// Green's-theorem integral of the pixel response centred at `(u0, v0)` along one piece:
    /// `∮ M dy` with `M = A(x−u0) a(y−v0)` (and the moment integrands when enabled).
    fn piece_integral(&self, e: &Edge, p: &Piece, u0: f64, v0: f64, pts: &mut Vec<(f64, [f64; 2])>) -> Moments {
        let k = &self.kern;
        let r = k.radius();
        if p.bb[3] < v0 - r || p.bb[2] > v0 + r || p.bb[1] < u0 - r {
            return [0.0; 3];
        }
        if p.bb[0] > u0 + r {
            // Entirely right of the support: A = 1, B = 0.
            let (ya, yb) = (p.qa[1] - v0, p.qb[1] - v0);
            let iy = if self.moments {
                k.big_b_fast(yb) - k.big_b_fast(ya)
            } else {
                0.0
            };
            return [k.big_a_fast(yb) - k.big_a_fast(ya), 0.0, iy];
        }
        if self.fixed.is_some() {
            let mut s = [0.0; 3];
            for n in &self.nodes[p.n0..p.n1] {
                let dy = n.v - v0;
                if dy.abs() > r {
                    continue;
                }
                let dx = n.u - u0;
                if dx < -r {
                    continue;
                }
                let ay = k.a_fast(dy);
                let ax = k.big_a_fast(dx);
                s[0] += n.w * ax * ay;
                if self.moments {
                    s[1] += n.w * k.big_b_fast(dx) * ay;
                    s[2] += n.w * ax * dy * ay;
                }
            }
            return s;
        }
        pts.clear();
        pts.push((p.ta, p.qa));
        pts.push((p.tb, p.qb));
        for &lev in k.levels() {
            let exact = lev.abs() == 0.5;
            let tol = if exact { self.exact_tol } else { 1e-3 };
            for (axis, c) in [(0usize, u0), (1usize, v0)] {
                let target = c + lev;
                if (p.qa[axis] - target) * (p.qb[axis] - target) < 0.0 {
                    pts.push(self.root(e, p, axis, target, tol));
                }
            }
        }
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut s = [0.0; 3];
        for i in 0..pts.len() - 1 {
            let (t0, q0) = pts[i];
            let (t1, q1) = pts[i + 1];
            if !(t1 > t0) {
                continue;
            }
            let xm = 0.5 * (q0[0] + q1[0]) - u0;
            let ym = 0.5 * (q0[1] + q1[1]) - v0;
            if xm > r {
                s[0] += k.big_a_fast(q1[1] - v0) - k.big_a_fast(q0[1] - v0);
                if self.moments {
                    s[2] += k.big_b_fast(q1[1] - v0) - k.big_b_fast(q0[1] - v0);
                }
                continue;
            }
            if xm < -r || ym.abs() > r {
                continue;
            }
            let h = 0.5 * (t1 - t0);
            let c = 0.5 * (t1 + t0);
            for (x, w) in self.gl_x.iter().zip(&self.gl_w) {
                let (q, dq) = self.eval(e, c + h * x);
                let (dx, dy) = (q[0] - u0, q[1] - v0);
                let ay = k.a_fast(dy);
                if ay == 0.0 {
                    continue;
                }
                let wd = w * h * dq[1];
                let ax = k.big_a_fast(dx);
                s[0] += wd * ax * ay;
                if self.moments {
                    s[1] += wd * k.big_b_fast(dx) * ay;
                    s[2] += wd * ax * dy * ay;
                }
            }
        }
        s
    }

    fn rect_integral(&self, g: &RectGeom, u0: f64, v0: f64, pts: &mut Vec<(f64, [f64; 2])>) -> Moments {
        let mut s = [0.0; 3];
        for e in &g.edges {
            for p in &e.pieces {
                let m = self.piece_integral(e, p, u0, v0, pts);
                s[0] += m[0];
                s[1] += m[1];
                s[2] += m[2];
            }
        }
        [s[0] * g.sign, s[1] * g.sign, s[2] * g.sign]
    }

    /// Board point seen at pixel `(u, v)` and the local scale (mm per px, the largest singular
    /// value of the inverse projection Jacobian).
    fn board_point(&self, u: f64, v: f64) -> Option<([f64; 2], f64)> {
        let n = self.intr.undistort(u, v).ok()?;
        let d = Vec3::new(n.x, n.y, 1.0);
        let nc = self.pose.r.column(2).into_owned();
        let den = nc.dot(&d);
        if !(den.abs() > 1e-15) {
            return None;
        }
        let lam = nc.dot(&self.pose.t_mm) / den;
        if !(lam > 0.0 && lam.is_finite()) {
            return None;
        }
        let xa = self.pose.r.transpose() * (d * lam - self.pose.t_mm);
        let pr = self.intr.project_point(&self.pose, &Vec3::new(xa.x, xa.y, 0.0)).ok()?;
        let j = pr.d_point;
        let (a, b, c, dd) = (j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)]);
        let ss = a * a + b * b + c * c + dd * dd;
        let det = a * dd - b * c;
        let disc = (ss * ss - 4.0 * det * det).max(0.0).sqrt();
        let smin2 = 0.5 * (ss - disc);
        // Guard the cancellation: smin² ≥ det² / smax².
        let smin2 = smin2.max(det * det / (0.5 * (ss + disc)).max(1e-300));
        if !(smin2 > 0.0) {
            return None;
        }
        Some(([xa.x, xa.y], 1.0 / smin2.sqrt()))
    }

    /// Classify every rectangle for a pixel region `[x0, x1] × [y0, y1]` (pixel centres):
    /// returns the summed weight of rectangles that cover the whole support and the indices of
    /// those that need the exact integral.
    fn classify(&self, x0: f64, x1: f64, y0: f64, y1: f64, partial: &mut Vec<usize>) -> f64 {
        partial.clear();
        let r = self.kern.radius();
        let (ex0, ex1, ey0, ey1) = (x0 - r, x1 + r, y0 - r, y1 + r);
        // Board-space disc around the region's centre.
        let (cu, cv) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        let mut disc: Option<([f64; 2], f64)> = None;
        if let Some((c, s0)) = self.board_point(cu, cv) {
            let mut smax = s0;
            let mut ok = true;
            for (u, v) in [(ex0, ey0), (ex1, ey0), (ex0, ey1), (ex1, ey1)] {
                match self.board_point(u, v) {
                    Some((_, s)) => smax = smax.max(s),
                    None => {
                        ok = false;
                        break;
                    }
                }
            }
            if ok {
                let half = 0.5 * ((ex1 - ex0).powi(2) + (ey1 - ey0).powi(2)).sqrt();
                disc = Some((c, 1.2 * smax * half + 1e-9));
            }
        }
        let mut full = 0.0;
        for (k, g) in self.rects.iter().enumerate() {
            if g.bb[1] < ex0 || g.bb[0] > ex1 || g.bb[3] < ey0 || g.bb[2] > ey1 {
                continue;
            }
            if let Some((c, rho)) = disc {
                let b = &g.board;
                if c[0] + rho < b[0] || c[0] - rho > b[1] || c[1] + rho < b[2] || c[1] - rho > b[3] {
                    continue;
                }
                if c[0] - rho >= b[0] && c[0] + rho <= b[1] && c[1] - rho >= b[2] && c[1] + rho <= b[3] {
                    full += g.w;
                    continue;
                }
            }
            partial.push(k);
        }
        full
    }

    /// Mean irradiance (reflectance units, before exposure) of every pixel: `[I0, Iu, Iv]` with
    /// the first moments used for the vignetting correction.
    fn render_rows(&self, y_start: usize, rows: usize, bg: f64, out: &mut [[f64; 3]]) {
        let w = self.width;
        let mut partial = Vec::new();
        let mut pts = Vec::with_capacity(64);
        let mut tx = 0;
        while tx < w {
            let tw = TILE.min(w - tx);
            let (x0, x1) = (self.ox + tx as f64, self.ox + (tx + tw - 1) as f64);
            let (y0, y1) = (self.oy + y_start as f64, self.oy + (y_start + rows - 1) as f64);
            let full = self.classify(x0, x1, y0, y1, &mut partial);
            for yy in 0..rows {
                let v0 = self.oy + (y_start + yy) as f64;
                for xx in tx..tx + tw {
                    let u0 = self.ox + xx as f64;
                    let mut s = [bg + full, 0.0, 0.0];
                    for &k in &partial {
                        let g = &self.rects[k];
                        let m = self.rect_integral(g, u0, v0, &mut pts);
                        s[0] += g.w * m[0];
                        s[1] += g.w * m[1];
                        s[2] += g.w * m[2];
                    }
                    out[yy * w + xx] = s;
                }
            }
            tx += tw;
        }
    }

    /// The mean electrons of every pixel (row-major, `width × height`).
    pub(crate) fn render(&self, scene: &BoardScene) -> Vec<f64> {
        let (w, h) = (self.width, self.height);
        let mut out = vec![0.0; w * h];
        let bg = scene.background;
        let vig: &Vignetting = &scene.vignetting;
        let cam = &scene.camera;
        let expo = scene.exposure_e;
        out.par_chunks_mut(TILE * w).enumerate().for_each(|(ty, chunk)| {
            let y_start = ty * TILE;
            let rows = chunk.len() / w;
            let mut m = vec![[0.0; 3]; rows * w];
            self.render_rows(y_start, rows, bg, &mut m);
            for yy in 0..rows {
                for xx in 0..w {
                    let s = m[yy * w + xx];
                    let e = if self.moments {
                        let (f, g) = vig.factor(cam, self.ox + xx as f64, self.oy + (y_start + yy) as f64);
                        f * s[0] + g[0] * s[1] + g[1] * s[2]
                    } else {
                        s[0]
                    };
                    chunk[yy * w + xx] = expo * e;
                }
            }
        });
        out
    }

    /// Exact pixel response mass of the board pattern at one pixel (reflectance units, no
    /// vignetting), for tests.
    pub(crate) fn pixel(&self, bg: f64, u0: f64, v0: f64) -> f64 {
        let mut pts = Vec::new();
        let mut s = bg;
        for g in &self.rects {
            s += g.w * self.rect_integral(g, u0, v0, &mut pts)[0];
        }
        s
    }
}

/// Render the mean electron image of a board scene (no noise, no quantisation).
pub fn render_board_electrons(scene: &BoardScene) -> Result<Image, SimError> {
    if let Some((radius, n)) = scene.blur.defocus() {
        scene.validate()?;
        return Ok(Image {
            width: scene.camera.width,
            height: scene.camera.height,
            data: render_defocused(scene, radius, n)?,
        });
    }
    let r = BoardRenderer::new(scene)?;
    Ok(Image {
        width: scene.camera.width,
        height: scene.camera.height,
        data: r.render(scene),
    })
}

/// The defocused frame (see [`crate::defocus`]): for each of the `n × n` sub-pixel offsets
/// `(a/n, b/n)` that the disc's cells use, one exact render (box ⊗ Gaussian, with vignetting)
/// on the camera's pixel grid shifted by that offset and grown by the disc's reach, added into
/// the output with the exact disc area of every cell of that offset.
fn render_defocused(scene: &BoardScene, radius: f64, n: u32) -> Result<Vec<f64>, SimError> {
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let taps = crate::defocus::pillbox_taps(radius, n);
    let nn = n as i64;
    // Taps by sub-pixel offset: (integer shift I, J, weight).
    let mut groups: Vec<Vec<(i64, i64, f64)>> = vec![Vec::new(); (n * n) as usize];
    for &(i, j, wt) in &taps {
        let (a, b) = (i.rem_euclid(nn), j.rem_euclid(nn));
        groups[(b * nn + a) as usize].push((i.div_euclid(nn), j.div_euclid(nn), wt));
    }
    let mut out = vec![0.0; w * h];
    for (k, g) in groups.iter().enumerate() {
        if g.is_empty() {
            continue;
        }
        let (a, b) = ((k as i64 % nn) as f64 / n as f64, (k as i64 / nn) as f64 / n as f64);
        let xlo = g.iter().map(|t| t.0).min().unwrap_or(0);
        let xhi = g.iter().map(|t| t.0).max().unwrap_or(0);
        let ylo = g.iter().map(|t| t.1).min().unwrap_or(0);
        let yhi = g.iter().map(|t| t.1).max().unwrap_or(0);
        let sw = w + (xhi - xlo) as usize;
        let sh = h + (yhi - ylo) as usize;
        let mut r = BoardRenderer::new(scene)?;
        r.width = sw;
        r.height = sh;
        r.ox = xlo as f64 + a;
        r.oy = ylo as f64 + b;
        let sub = r.render(scene);
        out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for &(ti, tj, wt) in g {
                let sy = (y as i64 + tj - ylo) as usize;
                let sx = (ti - xlo) as usize;
                let src = &sub[sy * sw + sx..sy * sw + sx + w];
                for (o, v) in row.iter_mut().zip(src) {
                    *o += wt * v;
                }
            }
        });
    }
    Ok(out)
}

/// The exact (ideal-irradiance) pixel value of a board scene at one pixel centre `(u, v)` — in
/// reflectance units, without exposure and vignetting — evaluated directly by Green's theorem
/// over every rectangle, with a given panel width (in PSF sigmas) and Gauss–Legendre order.
/// Meant for convergence checks of the renderer.
pub fn board_pixel_reference(
    scene: &BoardScene,
    u: f64,
    v: f64,
    panel_sigmas: f64,
    gl_points: usize,
) -> Result<f64, SimError> {
    let r = BoardRenderer::with_quadrature(
        scene,
        Quadrature::Adaptive {
            panel_sigmas,
            gl_points,
        },
    )?;
    Ok(r.pixel(scene.background, u, v))
}

/// Like [`board_pixel_reference`] but with the renderer's default quadrature (what
/// [`render_board_electrons`] computes at that pixel, before exposure and vignetting). For a
/// [`crate::Blur::Defocus`] scene both give the box ⊗ Gaussian value without the disc (one
/// sample of the disc average; [`board_pixel_defocus_reference`] gives the defocused value).
pub fn board_pixel(scene: &BoardScene, u: f64, v: f64) -> Result<f64, SimError> {
    let r = BoardRenderer::new(scene)?;
    Ok(r.pixel(scene.background, u, v))
}

/// Reference value of a defocused board pixel for accuracy tests, independent of the renderer's
/// sub-pixel cell grid: the disc average `(1/πR²) ∫ I_K(u + d) dd` of the exact box ⊗ Gaussian
/// pixel value (reflectance units, no exposure, no vignetting) by Gauss–Legendre in the radius
/// (`n_r` points on each of `panels` equal rings) and the trapezoidal rule in the angle
/// (`n_theta` points, exact for a periodic integrand). `scene.blur` must be `Defocus`.
pub fn board_pixel_defocus_reference(
    scene: &BoardScene,
    u: f64,
    v: f64,
    panels: usize,
    n_r: usize,
    n_theta: usize,
) -> Result<f64, SimError> {
    let Some((radius, _)) = scene.blur.defocus() else {
        return Err(SimError::Invalid("the reference needs a defocus blur"));
    };
    let r = BoardRenderer::new(scene)?;
    let (gx, gw) = gauss_legendre(n_r);
    let mut pts = Vec::new();
    let mut s = 0.0;
    for p in 0..panels {
        let (r0, r1) = (
            radius * p as f64 / panels as f64,
            radius * (p + 1) as f64 / panels as f64,
        );
        for (x, w) in gx.iter().zip(&gw) {
            let rho = 0.5 * (r0 + r1) + 0.5 * (r1 - r0) * x;
            let wr = w * 0.5 * (r1 - r0) * rho;
            let mut ring = 0.0;
            for k in 0..n_theta {
                let t = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / n_theta as f64;
                let mut val = scene.background;
                for g in &r.rects {
                    val += g.w * r.rect_integral(g, u + rho * t.cos(), v + rho * t.sin(), &mut pts)[0];
                }
                ring += val;
            }
            s += wr * ring * 2.0 * std::f64::consts::PI / n_theta as f64;
        }
    }
    Ok(s / (std::f64::consts::PI * radius * radius))
}
