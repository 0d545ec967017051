//! The closed-form start of the bundle: per-view homographies, the focal lengths from Zhang's
//! constraints, and each view's pose.
//!
//! For a board on the plane `z = 0`, the image of board point `(X, Y)` is `H (X, Y, 1)ᵀ` with
//! `H = λ K [r₁ r₂ t]`. Because `r₁` and `r₂` are orthonormal, each view gives two equations on
//! `ω = K⁻ᵀ K⁻¹`: `h₁ᵀ ω h₂ = 0` and `h₁ᵀ ω h₁ = h₂ᵀ ω h₂` (Zhang 2000). With the principal
//! point at the image centre and no skew, `ω = diag(1/fx², 1/fy², 1)` after centring, and the
//! equations are linear in `1/fx²`, `1/fy²`: least squares over all views. This is the form of
//! the start that stays well-conditioned on few or weakly tilted views (the full five-parameter
//! Zhang solution is very sensitive to noise there); the bundle then frees the principal point.
//! Distortion starts at zero.

use acv_core::camera::Intrinsics;
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::rotation::orthonormalize;
use nalgebra::{Matrix2, SMatrix, SymmetricEigen, Vector2};

use crate::CalibError;
use crate::view::View;

/// The plane-to-image homography of one view by the normalised DLT (Hartley's conditioning of
/// both point sets), scaled to unit Frobenius norm; `None` when the points do not determine it
/// (collinear, or too few distinct points).
pub fn homography(points_mm: &[[f64; 3]], pixels: &[[f64; 2]]) -> Option<Mat3> {
    let n = points_mm.len();
    if n < 4 || pixels.len() != n {
        return None;
    }
    let (tb, _) = conditioning(points_mm.iter().map(|p| (p[0], p[1])), n)?;
    let (ti, ti_inv) = conditioning(pixels.iter().map(|p| (p[0], p[1])), n)?;
    // Accumulate AᵀA of the 2n × 9 DLT system directly (9 × 9).
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (p, q) in points_mm.iter().zip(pixels) {
        let b = tb * Vec3::new(p[0], p[1], 1.0);
        let i = ti * Vec3::new(q[0], q[1], 1.0);
        let (x, y) = (b.x / b.z, b.y / b.z);
        let (u, v) = (i.x / i.z, i.y / i.z);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for a in 0..9 {
            for c in 0..9 {
                ata[(a, c)] += r1[a] * r1[c] + r2[a] * r2[c];
            }
        }
    }
    let eig = SymmetricEigen::new(ata);
    let mut k = 0;
    for j in 1..9 {
        if eig.eigenvalues[j] < eig.eigenvalues[k] {
            k = j;
        }
    }
    // The null space must be one-dimensional: the second smallest eigenvalue well above it.
    let mut sorted: Vec<f64> = eig.eigenvalues.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    if !(sorted[1] > 1e-9 * sorted[8]) {
        return None;
    }
    let h = eig.eigenvectors.column(k);
    let hn = Mat3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = ti_inv * hn * tb;
    let norm = h.norm();
    (norm > 0.0 && h.iter().all(|v| v.is_finite())).then(|| h / norm)
}

/// Hartley conditioning: the similarity that moves the points' centroid to the origin and their
/// mean distance to √2, and its inverse.
fn conditioning(points: impl Iterator<Item = (f64, f64)> + Clone, n: usize) -> Option<(Mat3, Mat3)> {
    let (sx, sy) = points.clone().fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let (mx, my) = (sx / n as f64, sy / n as f64);
    let d = points
        .map(|(x, y)| ((x - mx).powi(2) + (y - my).powi(2)).sqrt())
        .sum::<f64>()
        / n as f64;
    if !(d > 0.0 && d.is_finite()) {
        return None;
    }
    let s = core::f64::consts::SQRT_2 / d;
    let t = Mat3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0);
    let t_inv = Mat3::new(1.0 / s, 0.0, mx, 0.0, 1.0 / s, my, 0.0, 0.0, 1.0);
    Some((t, t_inv))
}

/// The focal lengths from the homographies, the principal point at `(cx, cy)` and no skew.
/// Falls back to one common focal length when the two are not separately determined (views
/// tilted about one axis only); fails when not even that is positive.
pub fn focal_lengths(hs: &[Mat3], cx: f64, cy: f64) -> Result<(f64, f64), CalibError> {
    let c_inv = Mat3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let mut ata = Matrix2::<f64>::zeros();
    let mut atb = Vector2::<f64>::zeros();
    // The common-focal form: one unknown 1/f².
    let (mut aa1, mut ab1) = (0.0, 0.0);
    for h in hs {
        let hc = c_inv * h;
        let hc = hc / hc.norm();
        let (h1, h2) = (hc.column(0), hc.column(1));
        let rows = [
            ([h1.x * h2.x, h1.y * h2.y], -h1.z * h2.z),
            (
                [h1.x * h1.x - h2.x * h2.x, h1.y * h1.y - h2.y * h2.y],
                -(h1.z * h1.z - h2.z * h2.z),
            ),
        ];
        for (a, b) in rows {
            let a = Vector2::new(a[0], a[1]);
            ata += a * a.transpose();
            atb += a * b;
            let s = a[0] + a[1];
            aa1 += s * s;
            ab1 += s * b;
        }
    }
    if let Some(inv) = ata.try_inverse() {
        let w = inv * atb;
        if w[0] > 0.0 && w[1] > 0.0 {
            let (fx, fy) = (1.0 / w[0].sqrt(), 1.0 / w[1].sqrt());
            if (fx / fy).max(fy / fx) < 1.5 && fx.is_finite() && fy.is_finite() {
                return Ok((fx, fy));
            }
        }
    }
    if aa1 > 0.0 {
        let w = ab1 / aa1;
        if w > 0.0 && w.is_finite() {
            let f = 1.0 / w.sqrt();
            return Ok((f, f));
        }
    }
    Err(CalibError::DegenerateStart)
}

/// A view's pose from its homography and the intrinsics (distortion ignored): `K⁻¹ H` scaled so
/// that its first two columns have unit mean length, the board in front of the camera, and the
/// rotation made orthonormal.
pub fn pose_from_homography(h: &Mat3, k: &Intrinsics) -> Option<Pose> {
    let k_inv = Mat3::new(
        1.0 / k.fx,
        0.0,
        -k.cx / k.fx,
        0.0,
        1.0 / k.fy,
        -k.cy / k.fy,
        0.0,
        0.0,
        1.0,
    );
    let m = k_inv * h;
    let (c1, c2, c3): (Vec3, Vec3, Vec3) = (m.column(0).into(), m.column(1).into(), m.column(2).into());
    let mut lambda = 2.0 / (c1.norm() + c2.norm());
    if c3.z * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1 = c1 * lambda;
    let r2 = c2 * lambda;
    let r3 = r1.cross(&r2);
    let r = orthonormalize(&Mat3::from_columns(&[r1, r2, r3]))?;
    let t = c3 * lambda;
    let pose = Pose { r, t_mm: t };
    pose.is_finite().then_some(pose)
}

/// The closed-form start for a set of views: the intrinsics (distortion zero, principal point at
/// the image centre) and one pose per view (`None` for a view whose homography is undetermined).
pub fn start(views: &[View], width: f64, height: f64) -> Result<(Intrinsics, Vec<Option<Pose>>), CalibError> {
    let hs: Vec<Option<Mat3>> = views.iter().map(|v| homography(&v.points_mm, &v.pixels)).collect();
    let good: Vec<Mat3> = hs.iter().flatten().copied().collect();
    if good.is_empty() {
        return Err(CalibError::DegenerateStart);
    }
    let (cx, cy) = ((width - 1.0) / 2.0, (height - 1.0) / 2.0);
    let (fx, fy) = focal_lengths(&good, cx, cy)?;
    let k = Intrinsics {
        fx,
        fy,
        cx,
        cy,
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };
    let poses = hs
        .iter()
        .map(|h| h.and_then(|h| pose_from_homography(&h, &k)))
        .collect();
    Ok((k, poses))
}
