//! Closed-form starting poses for the iterative resections.
//!
//! - Planar point sets: a normalised-DLT homography, then IPPE (Collins & Bartoli, "Infinitesimal
//!   plane-based pose estimation", IJCV 2014), which yields **both** poses of the planar two-fold
//!   ambiguity; both are refined and compared by the caller.
//! - General point sets: a normalised DLT of the 3×4 projection matrix, projected onto SO(3).
//! - The 4-DOF problem: with the tilt known, `R = R0 · Rot(m, φ)` is linear in `(cos φ, sin φ)`,
//!   so `(cos φ, sin φ, t)` follows from one linear least-squares solve — no ambiguity at all.
//!
//! Everything works on undistorted, normalised image coordinates and streams over the points,
//! recomputing the undistortion rather than storing it (no allocation).

use nalgebra::{Matrix3x4, SMatrix, SVector, SymmetricEigen, Vector2};

use super::{Correspondences, ResectError};
use crate::camera::Intrinsics;
use crate::math::{Mat3, Vec3, abs, cbrt, norm3, sqrt};
use crate::pose::Pose;
use crate::rotation::orthonormalize;

/// Below this ratio of the smallest to the largest spread the points are initialised as planar
/// (the refinement then uses the true 3-D coordinates).
const PLANAR_RATIO: f64 = 1e-2;
/// Below this ratio of the middle to the largest spread the points are collinear.
const COLLINEAR_RATIO: f64 = 1e-7;

/// The shape of a point set.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Shape {
    /// Nearly planar: centroid and a right-handed basis whose third column is the plane normal.
    Planar { centroid: Vec3, basis: Mat3 },
    /// Properly three-dimensional.
    General,
    /// All points on (or within rounding of) one line.
    Collinear,
}

fn point(c: &Correspondences<'_>, i: usize) -> Vec3 {
    let p = c.points_mm[i];
    Vec3::new(p[0], p[1], p[2])
}

/// Classify the point set by the spread of its scatter matrix.
pub(crate) fn analyse(c: &Correspondences<'_>) -> Result<Shape, ResectError> {
    let n = c.len();
    let mut centroid = Vec3::zeros();
    for i in 0..n {
        centroid += point(c, i);
    }
    centroid /= n as f64;
    let mut scatter = Mat3::zeros();
    for i in 0..n {
        let d = point(c, i) - centroid;
        scatter += d * d.transpose();
    }
    scatter /= n as f64;
    let eig = SymmetricEigen::try_new(scatter, 1e-15, 200).ok_or(ResectError::DegenerateGeometry)?;
    // Sort eigenpairs by decreasing value.
    let mut idx = [0usize, 1, 2];
    idx.sort_unstable_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let l = [
        eig.eigenvalues[idx[0]],
        eig.eigenvalues[idx[1]],
        eig.eigenvalues[idx[2]],
    ];
    let extent = sqrt(l[0].max(0.0));
    let scale = norm3(&centroid).max(extent);
    if !(extent > 1e-12 * scale) || extent == 0.0 {
        return Err(ResectError::CoincidentPoints);
    }
    let mid = sqrt(l[1].max(0.0));
    let small = sqrt(l[2].max(0.0));
    if mid < COLLINEAR_RATIO * extent {
        return Ok(Shape::Collinear);
    }
    if small < PLANAR_RATIO * extent {
        let e1: Vec3 = eig.eigenvectors.column(idx[0]).into();
        let e2: Vec3 = eig.eigenvectors.column(idx[1]).into();
        let e3 = e1.cross(&e2);
        let basis = Mat3::from_columns(&[e1, e2, e3 / norm3(&e3)]);
        return Ok(Shape::Planar { centroid, basis });
    }
    Ok(Shape::General)
}

/// Undistorted normalised coordinates of pixel `i`.
fn ray(cam: &Intrinsics, c: &Correspondences<'_>, i: usize) -> Result<Vector2<f64>, ResectError> {
    let p = c.pixels[i];
    cam.undistort(p[0], p[1]).map_err(|_| ResectError::UndistortFailed)
}

/// Centroid and scale (√2 / mean distance) of the rays, for Hartley normalisation.
fn ray_normaliser(cam: &Intrinsics, c: &Correspondences<'_>) -> Result<(Vector2<f64>, f64), ResectError> {
    let n = c.len();
    let mut m = Vector2::zeros();
    for i in 0..n {
        m += ray(cam, c, i)?;
    }
    m /= n as f64;
    let mut d = 0.0;
    for i in 0..n {
        d += (ray(cam, c, i)? - m).norm();
    }
    d /= n as f64;
    if !(d > 0.0) || !d.is_finite() {
        return Err(ResectError::DegenerateImage);
    }
    Ok((m, core::f64::consts::SQRT_2 / d))
}

/// Eigenvector of the smallest eigenvalue of a symmetric matrix (one function per size: the
/// generic bounds of nalgebra's decompositions are not worth spelling out for two sizes).
macro_rules! null_vector_fn {
    ($name:ident, $k:literal) => {
        fn $name(ata: SMatrix<f64, $k, $k>) -> Result<SVector<f64, $k>, ResectError> {
            if !ata.iter().all(|x| x.is_finite()) {
                return Err(ResectError::NonFinite);
            }
            let eig = SymmetricEigen::try_new(ata, 1e-15, 500).ok_or(ResectError::DegenerateGeometry)?;
            let mut best = 0;
            for i in 1..$k {
                if eig.eigenvalues[i] < eig.eigenvalues[best] {
                    best = i;
                }
            }
            Ok(eig.eigenvectors.column(best).into())
        }
    };
}
null_vector_fn!(null_vector9, 9);
null_vector_fn!(null_vector12, 12);

/// Homography `H` mapping plane coordinates `(X, Y, 1)` to normalised image rays, by the
/// normalised DLT.
fn homography(cam: &Intrinsics, c: &Correspondences<'_>, centroid: &Vec3, basis: &Mat3) -> Result<Mat3, ResectError> {
    let n = c.len();
    let plane = |i: usize| {
        let q = basis.transpose() * (point(c, i) - centroid);
        Vector2::new(q.x, q.y)
    };
    let mut pd = 0.0;
    for i in 0..n {
        pd += plane(i).norm();
    }
    pd /= n as f64;
    let ps = core::f64::consts::SQRT_2 / pd;
    let (rm, rs) = ray_normaliser(cam, c)?;
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..n {
        let p = plane(i) * ps;
        let r = (ray(cam, c, i)? - rm) * rs;
        let (xx, yy) = (p.x, p.y);
        let a1 = SVector::<f64, 9>::from_column_slice(&[-xx, -yy, -1.0, 0.0, 0.0, 0.0, r.x * xx, r.x * yy, r.x]);
        let a2 = SVector::<f64, 9>::from_column_slice(&[0.0, 0.0, 0.0, -xx, -yy, -1.0, r.y * xx, r.y * yy, r.y]);
        ata += a1 * a1.transpose() + a2 * a2.transpose();
    }
    let h = null_vector9(ata)?;
    let hn = Mat3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let tp = Mat3::new(ps, 0.0, 0.0, 0.0, ps, 0.0, 0.0, 0.0, 1.0);
    let ti = Mat3::new(1.0 / rs, 0.0, rm.x, 0.0, 1.0 / rs, rm.y, 0.0, 0.0, 1.0);
    let hm = ti * hn * tp;
    if abs(hm[(2, 2)]) < 1e-300 || !hm.iter().all(|x| x.is_finite()) {
        return Err(ResectError::DegenerateImage);
    }
    Ok(hm / hm[(2, 2)])
}

/// IPPE: the two rotations (plane → camera) compatible with the homography's first-order
/// behaviour at the plane origin.
fn ippe_rotations(h: &Mat3) -> Result<[Mat3; 2], ResectError> {
    let v = Vector2::new(h[(0, 2)], h[(1, 2)]);
    let j = nalgebra::Matrix2::new(
        h[(0, 0)] - h[(2, 0)] * h[(0, 2)],
        h[(0, 1)] - h[(2, 1)] * h[(0, 2)],
        h[(1, 0)] - h[(2, 0)] * h[(1, 2)],
        h[(1, 1)] - h[(2, 1)] * h[(1, 2)],
    );
    // Rv rotates the z axis onto the ray through v.
    let tn = v.norm();
    let rv = if tn < 1e-300 {
        Mat3::identity()
    } else {
        let s = sqrt(1.0 + tn * tn);
        let costh = 1.0 / s;
        let sinth = sqrt(1.0 - 1.0 / (s * s));
        let k = Mat3::new(0.0, 0.0, v.x, 0.0, 0.0, v.y, -v.x, -v.y, 0.0) / tn;
        Mat3::identity() + k * sinth + k * k * (1.0 - costh)
    };
    let b = nalgebra::Matrix2x3::new(1.0, 0.0, -v.x, 0.0, 1.0, -v.y) * rv.fixed_view::<3, 2>(0, 0);
    let binv = b.try_inverse().ok_or(ResectError::DegenerateImage)?;
    let a = binv * j;
    let aat = a * a.transpose();
    let gamma = sqrt(
        0.5 * (aat[(0, 0)]
            + aat[(1, 1)]
            + sqrt((aat[(0, 0)] - aat[(1, 1)]) * (aat[(0, 0)] - aat[(1, 1)]) + 4.0 * aat[(0, 1)] * aat[(0, 1)])),
    );
    if !(gamma > 0.0) || !gamma.is_finite() {
        return Err(ResectError::DegenerateImage);
    }
    let r22 = a / gamma;
    let hh = nalgebra::Matrix2::identity() - r22.transpose() * r22;
    let mut bb = Vector2::new(sqrt(hh[(0, 0)].max(0.0)), sqrt(hh[(1, 1)].max(0.0)));
    if hh[(0, 1)] < 0.0 {
        bb.y = -bb.y;
    }
    let c1 = Vec3::new(r22[(0, 0)], r22[(1, 0)], bb.x);
    let c2 = Vec3::new(r22[(0, 1)], r22[(1, 1)], bb.y);
    let d = c1.cross(&c2);
    let r1 = rv
        * Mat3::new(
            r22[(0, 0)],
            r22[(0, 1)],
            d.x,
            r22[(1, 0)],
            r22[(1, 1)],
            d.y,
            bb.x,
            bb.y,
            d.z,
        );
    let r2 = rv
        * Mat3::new(
            r22[(0, 0)],
            r22[(0, 1)],
            -d.x,
            r22[(1, 0)],
            r22[(1, 1)],
            -d.y,
            -bb.x,
            -bb.y,
            d.z,
        );
    let r1 = orthonormalize(&r1).ok_or(ResectError::DegenerateImage)?;
    let r2 = orthonormalize(&r2).ok_or(ResectError::DegenerateImage)?;
    Ok([r1, r2])
}

/// Least-squares translation for a known rotation (artefact → camera).
pub(crate) fn translation_for(cam: &Intrinsics, c: &Correspondences<'_>, r: &Mat3) -> Result<Vec3, ResectError> {
    let mut ata = Mat3::zeros();
    let mut atb = Vec3::zeros();
    for i in 0..c.len() {
        let q = r * point(c, i);
        let x = ray(cam, c, i)?;
        let a1 = Vec3::new(1.0, 0.0, -x.x);
        let a2 = Vec3::new(0.0, 1.0, -x.y);
        let b1 = -(q.x - x.x * q.z);
        let b2 = -(q.y - x.y * q.z);
        ata += a1 * a1.transpose() + a2 * a2.transpose();
        atb += a1 * b1 + a2 * b2;
    }
    let t = ata.cholesky().ok_or(ResectError::DegenerateImage)?.solve(&atb);
    if t.iter().all(|x| x.is_finite()) {
        Ok(t)
    } else {
        Err(ResectError::NonFinite)
    }
}

/// Both IPPE starting poses of a planar set (artefact frame).
pub(crate) fn planar_candidates(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    centroid: &Vec3,
    basis: &Mat3,
) -> Result<[Pose; 2], ResectError> {
    let h = homography(cam, c, centroid, basis)?;
    let rots = ippe_rotations(&h)?;
    let mut out = [Pose::identity(); 2];
    for (k, rp) in rots.iter().enumerate() {
        let r = rp * basis.transpose();
        let t = translation_for(cam, c, &r)?;
        out[k] = Pose { r, t_mm: t };
    }
    Ok(out)
}

/// Starting pose of a general (non-planar) set by the normalised DLT.
pub(crate) fn dlt_pose(cam: &Intrinsics, c: &Correspondences<'_>) -> Result<Pose, ResectError> {
    let n = c.len();
    let mut m3 = Vec3::zeros();
    for i in 0..n {
        m3 += point(c, i);
    }
    m3 /= n as f64;
    let mut d3 = 0.0;
    for i in 0..n {
        d3 += norm3(&(point(c, i) - m3));
    }
    d3 /= n as f64;
    let s3 = sqrt(3.0) / d3;
    let (rm, rs) = ray_normaliser(cam, c)?;
    let mut ata = SMatrix::<f64, 12, 12>::zeros();
    for i in 0..n {
        let p = (point(c, i) - m3) * s3;
        let r = (ray(cam, c, i)? - rm) * rs;
        let (x, y, z) = (p.x, p.y, p.z);
        let a1 = SVector::<f64, 12>::from_column_slice(&[
            x,
            y,
            z,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -r.x * x,
            -r.x * y,
            -r.x * z,
            -r.x,
        ]);
        let a2 = SVector::<f64, 12>::from_column_slice(&[
            0.0,
            0.0,
            0.0,
            0.0,
            x,
            y,
            z,
            1.0,
            -r.y * x,
            -r.y * y,
            -r.y * z,
            -r.y,
        ]);
        ata += a1 * a1.transpose() + a2 * a2.transpose();
    }
    let p = null_vector12(ata)?;
    let pn = Matrix3x4::new(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11]);
    let ti = Mat3::new(1.0 / rs, 0.0, rm.x, 0.0, 1.0 / rs, rm.y, 0.0, 0.0, 1.0);
    let mut t3 = nalgebra::Matrix4::identity() * s3;
    t3[(3, 3)] = 1.0;
    t3[(0, 3)] = -s3 * m3.x;
    t3[(1, 3)] = -s3 * m3.y;
    t3[(2, 3)] = -s3 * m3.z;
    let pm = ti * pn * t3;
    let m: Mat3 = pm.fixed_view::<3, 3>(0, 0).into();
    let det = m.determinant();
    if !(abs(det) > 0.0) || !det.is_finite() {
        return Err(ResectError::DegenerateGeometry);
    }
    let lambda = cbrt(det);
    let r = orthonormalize(&(m / lambda)).ok_or(ResectError::DegenerateGeometry)?;
    // Re-solve t for the orthonormalised rotation (better than the scaled last column).
    let t = translation_for(cam, c, &r)?;
    Ok(Pose { r, t_mm: t })
}

/// Closed-form 4-DOF start. With `R = R0 · Rot(m, φ)`,
/// `X_c = a + sin φ · b + cos φ · e + t` where `a = R0 m mᵀ X`, `b = R0 (m × X)`,
/// `e = R0 (X - m mᵀ X)`, so each ray gives two equations linear in `q = (sin φ, cos φ)` and `t`.
/// `t` is eliminated (Schur complement), leaving a quadratic `qᵀ M q + 2 gᵀ q` on the unit circle,
/// which is minimised globally (64 samples, then Newton on `φ`) among the solutions that put the
/// points in front of the camera. For a planar artefact whose normal is `m` the equations are
/// homogeneous and the unit-circle constraint is what fixes the scale, so it must be enforced,
/// not dropped. Returns `(φ, t)`.
pub(crate) fn fourdof_start(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    r0: &Mat3,
    m: &Vec3,
) -> Result<(f64, Vec3), ResectError> {
    let mut g = SMatrix::<f64, 6, 6>::zeros();
    let mut centroid = Vec3::zeros();
    for i in 0..c.len() {
        let xa = point(c, i);
        centroid += xa;
        let along = m * m.dot(&xa);
        let a = r0 * along;
        let b = r0 * m.cross(&xa);
        let e = r0 * (xa - along);
        let x = ray(cam, c, i)?;
        let row1 =
            SVector::<f64, 6>::from_column_slice(&[b.x - x.x * b.z, e.x - x.x * e.z, 1.0, 0.0, -x.x, a.x - x.x * a.z]);
        let row2 =
            SVector::<f64, 6>::from_column_slice(&[b.y - x.y * b.z, e.y - x.y * e.z, 0.0, 1.0, -x.y, a.y - x.y * a.z]);
        g += row1 * row1.transpose() + row2 * row2.transpose();
    }
    centroid /= c.len() as f64;
    if !g.iter().all(|v| v.is_finite()) {
        return Err(ResectError::NonFinite);
    }
    let tt: Mat3 = g.fixed_view::<3, 3>(2, 2).into();
    let tinv = tt.try_inverse().ok_or(ResectError::DegenerateImage)?;
    let ct: nalgebra::Matrix2x3<f64> = g.fixed_view::<2, 3>(0, 2).into();
    let gt: Vec3 = g.fixed_view::<3, 1>(2, 5).into();
    let q2: nalgebra::Matrix2<f64> = g.fixed_view::<2, 2>(0, 0).into();
    let gq: Vector2<f64> = g.fixed_view::<2, 1>(0, 5).into();
    let mm = q2 - ct * tinv * ct.transpose();
    let gg = gq - ct * tinv * gt;
    let t_of = |q: &Vector2<f64>| -(tinv * (ct.transpose() * q + gt));
    let f = |phi: f64| {
        let q = Vector2::new(crate::math::sin(phi), crate::math::cos(phi));
        q.dot(&(mm * q)) + 2.0 * gg.dot(&q)
    };
    let depth_ok = |phi: f64| {
        let q = Vector2::new(crate::math::sin(phi), crate::math::cos(phi));
        let t = t_of(&q);
        let r = r0 * crate::rotation::axis_angle(m, phi);
        (r * centroid + t).z > 0.0
    };
    let mut best: Option<(f64, f64)> = None;
    const SAMPLES: usize = 64;
    for k in 0..SAMPLES {
        let phi = (k as f64) * (2.0 * core::f64::consts::PI / SAMPLES as f64) - core::f64::consts::PI;
        let v = f(phi);
        if depth_ok(phi) && best.is_none_or(|(_, bv)| v < bv) {
            best = Some((phi, v));
        }
    }
    let (mut phi, _) = best.ok_or(ResectError::PointBehindCamera)?;
    // Newton on f(φ) = M00 s² + 2 M01 s c + M11 c² + 2 g0 s + 2 g1 c.
    for _ in 0..20 {
        let (sn, cs) = (crate::math::sin(phi), crate::math::cos(phi));
        let d1 = 2.0 * (mm[(0, 0)] - mm[(1, 1)]) * sn * cs + 2.0 * mm[(0, 1)] * (cs * cs - sn * sn) + 2.0 * gg.x * cs
            - 2.0 * gg.y * sn;
        let d2 = 2.0 * (mm[(0, 0)] - mm[(1, 1)]) * (cs * cs - sn * sn)
            - 8.0 * mm[(0, 1)] * sn * cs
            - 2.0 * gg.x * sn
            - 2.0 * gg.y * cs;
        if !(d2 > 0.0) {
            break;
        }
        let step = d1 / d2;
        let step = step.clamp(-0.05, 0.05);
        phi -= step;
        if abs(step) < 1e-15 {
            break;
        }
    }
    let q = Vector2::new(crate::math::sin(phi), crate::math::cos(phi));
    let t = t_of(&q);
    if !(phi.is_finite() && t.iter().all(|v| v.is_finite())) {
        return Err(ResectError::DegenerateGeometry);
    }
    Ok((phi, t))
}
