//! The board-deformation parameters on synthetic views of a board bent by a known paraboloid:
//! `a`, `b` (and the intrinsics) are recovered within their reported uncertainty over many
//! seeded data sets, a flat board gives `a = b = 0` within sigma and the flat fit's intrinsics,
//! and a bent board fitted as flat is biased and leaves a floor (why the option exists).

use acv_calib::{BoardShape, Free, Options, View, calibrate};
use acv_core::camera::{Intrinsics, N_INTRINSICS};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use common::{H, W, board, truth};

mod common;

fn views(rng: &mut ChaCha8Rng, k: &Intrinsics, n: usize, sigma: f64, deformation_mm: [f64; 2]) -> Vec<View> {
    let mut shape = BoardShape::flat(&[View {
        name: String::new(),
        points_mm: board(),
        pixels: Vec::new(),
        sigma_px: Vec::new(),
    }]);
    assert_eq!(shape.centre_mm, [120.0, 75.0]);
    assert_eq!(shape.half_size_mm, [120.0, 75.0]);
    shape.deformation_mm = deformation_mm;
    common::views(rng, k, n, sigma, |p| shape.point(p)).0
}

fn options(deformation: bool) -> Options {
    Options {
        free: Free::ALL.fix_k3(),
        board_deformation: deformation,
        ..Options::default()
    }
}

#[test]
fn a_bent_board_is_recovered_within_its_uncertainty() {
    // 50 data sets of 12 views, sigma 0.1 px, the board bent by a = 0.8 mm, b = -0.5 mm (a
    // curl of 0.7 % of its width). Errors over the reported standard uncertainty: unit variance
    // within 20 % pooled over the 8 free intrinsics and a, b (500 values, correlated within a
    // set: a sampling spread of about 7-10 %); per parameter, 50 values have a variance whose
    // 99.9 % interval is [0.55, 1.6] (chi-square with 50 degrees of freedom).
    let k = truth();
    let d = [0.8, -0.5];
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let n = 50;
    let (mut s, mut mean) = ([0.0; N_INTRINSICS + 2], [0.0; 2]);
    let mut flat_floor = 0.0;
    let mut flat_fx_err = 0.0;
    for _ in 0..n {
        let v = views(&mut rng, &k, 12, 0.1, d);
        let c = calibrate(&v, W, H, &options(true)).unwrap();
        assert!(c.rejected_corners.len() <= 1, "{:?}", c.rejected_corners);
        let cd = c.board_deformation_covariance.unwrap();
        let std = c.std();
        for a in 0..N_INTRINSICS {
            if c.free.0[a] {
                let e = (c.intrinsics.to_array()[a] - k.to_array()[a]) / std[a];
                s[a] += e * e;
            }
        }
        for a in 0..2 {
            let e = (c.board.deformation_mm[a] - d[a]) / cd[a][a].sqrt();
            s[N_INTRINSICS + a] += e * e;
            mean[a] += e / n as f64;
        }
        // The same views fitted as flat: the bend is left in the residuals.
        let f = calibrate(&v, W, H, &options(false)).unwrap();
        assert!(f.board_deformation_covariance.is_none());
        flat_floor += f.floor_px / n as f64;
        flat_fx_err += ((f.intrinsics.fx - k.fx) / f.std()[0]).powi(2) / n as f64;
    }
    let per: Vec<f64> = s.iter().map(|x| x / n as f64).collect();
    let pooled = (per.iter().sum::<f64>() - per[8]) / 10.0;
    eprintln!(
        "variance of error/std: {per:?}, pooled {pooled:.3}, mean error/std of a, b {mean:?}; \
         flat fit: mean floor {flat_floor:.4} px, mean (fx error/std)^2 {flat_fx_err:.2}"
    );
    assert!((pooled - 1.0).abs() < 0.2, "pooled normalised variance {pooled}");
    for (a, v) in per.iter().enumerate() {
        if a != 8 {
            assert!((0.55..1.6).contains(v), "parameter {a}: normalised variance {v}");
        }
    }
    // No bias: the mean of 50 unit normals is within 3/sqrt(50) = 0.42 of 0.
    for m in mean {
        assert!(m.abs() < 0.42, "mean normalised error {m}");
    }
    // Fitted as flat, the bend needs a floor well above the noise to be explained (0.1 px)...
    assert!(flat_floor > 0.1, "flat floor {flat_floor}");
}

#[test]
fn a_flat_board_gives_zero_deformation_and_the_flat_result() {
    // a = b = 0: the deformation is 0 within its sigma, and the intrinsics are the flat fit's.
    // Every intrinsic of the deformed fit is within its sigma of the flat fit's. (The
    // difference of two nested fits of the same data has the covariance V_deformed - V_flat
    // (Hausman); that small difference of two covariances computed at two slightly different
    // solutions is printed, not asserted: where the deformation adds little variance, k2, it is
    // at the level of the linearisation's noise and can even come out negative.)
    let k = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let (mut za, mut zd, mut nz) = (0.0, 0.0, 0usize);
    for _ in 0..20 {
        let v = views(&mut rng, &k, 12, 0.1, [0.0, 0.0]);
        let c = calibrate(&v, W, H, &options(true)).unwrap();
        let f = calibrate(&v, W, H, &options(false)).unwrap();
        let cd = c.board_deformation_covariance.unwrap();
        for a in 0..2 {
            let z = c.board.deformation_mm[a] / cd[a][a].sqrt();
            assert!(z.abs() < 4.0, "deformation {a}: {z} sigma");
            za += z * z;
        }
        let (kc, kf) = (c.intrinsics.to_array(), f.intrinsics.to_array());
        for a in 0..N_INTRINSICS {
            if !c.free.0[a] {
                continue;
            }
            // Both covariances on the same scale (each is scaled by its own sigma0²).
            let dv = (c.covariance[(a, a)] / (c.sigma0 * c.sigma0) - f.covariance[(a, a)] / (f.sigma0 * f.sigma0))
                * c.sigma0
                * c.sigma0;
            let diff = kc[a] - kf[a];
            assert!(diff.abs() < c.std()[a], "param {a}: {diff} vs sigma {}", c.std()[a]);
            if dv > 0.01 * f.covariance[(a, a)] {
                zd += diff * diff / dv;
                nz += 1;
            }
        }
    }
    eprintln!(
        "a = b = 0: mean (a/sigma)^2 {:.3}; mean (difference / its sigma)^2 {:.3} over {nz}",
        za / 40.0,
        zd / nz.max(1) as f64
    );
}
