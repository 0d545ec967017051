//! The autocollimator characterisation on simulated runs against an angle reference: the
//! channel's parameters recovered within their reported uncertainty over many seeded runs, the
//! hold-out residuals at the level of the reference's uncertainty, degenerate runs refused.

use acv_calib::{AcPoint, CalibError, calibrate_autocollimator, validate_autocollimator};
use acv_core::autocollimation::{Autocollimator, normal_from_tilts};
use acv_core::nalgebra::{Matrix2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const ARCSEC: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// The instrument's channel (f = 50 mm / 3.45 um) with a 0.3 deg roll and 0.4 % anisotropy.
fn truth() -> (Autocollimator, f64) {
    let roll = 0.3f64.to_radians();
    let r = Matrix2::new(roll.cos(), -roll.sin(), roll.sin(), roll.cos());
    let s = Matrix2::new(1.002, 0.0, 0.0, 1.0 / 1.002);
    let mut ac = Autocollimator::new(14492.75, Vector2::new(1230.4, 1019.7));
    ac.coupling = r * s;
    (ac, roll)
}

/// A 7 x 7 grid of reference tilts over +-300 arcsec; the reference's own error N(0, u_ref) and
/// the spot's noise N(0, sigma_spot_px).
fn run(rng: &mut ChaCha8Rng, ac: &Autocollimator, u_ref_arcsec: f64, sigma_spot_px: f64) -> Vec<AcPoint> {
    let e = Normal::new(0.0, u_ref_arcsec * ARCSEC).unwrap();
    let s = Normal::new(0.0, sigma_spot_px).unwrap();
    let mut out = Vec::new();
    for i in -3..=3 {
        for j in -3..=3 {
            let (th, ps) = (i as f64 * 100.0 * ARCSEC, j as f64 * 100.0 * ARCSEC);
            let spot = ac
                .spot_from_normal(&normal_from_tilts(th + e.sample(rng), ps + e.sample(rng)))
                .unwrap();
            out.push(AcPoint {
                theta_ref_rad: th,
                psi_ref_rad: ps,
                u_ref_rad: u_ref_arcsec * ARCSEC,
                spot_px: [spot.x + s.sample(rng), spot.y + s.sample(rng)],
            });
        }
    }
    out
}

#[test]
fn channel_parameters_within_their_uncertainty() {
    // 200 runs, reference uncertainty 0.2 arcsec (the spot noise of 0.002 px is 0.03 arcsec,
    // negligible): the errors over the reported sigma of focal length, zero and roll must have
    // unit variance; from 200 runs the variance's spread is sqrt(2/200) = 0.1, 3 of those 0.3.
    let (ac, roll) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut s = [0.0; 4];
    let n = 200;
    for _ in 0..n {
        let pts = run(&mut rng, &ac, 0.2, 0.002);
        let c = calibrate_autocollimator(&pts).unwrap();
        let got = [
            c.autocollimator.focal_px,
            c.autocollimator.zero_px.x,
            c.autocollimator.zero_px.y,
            c.roll_rad,
        ];
        let want = [
            ac.focal_px * ac.coupling.determinant().sqrt(),
            ac.zero_px.x,
            ac.zero_px.y,
            roll,
        ];
        for k in 0..4 {
            s[k] += ((got[k] - want[k]) / c.std[k]).powi(2);
        }
    }
    let v: Vec<f64> = s.iter().map(|x| x / n as f64).collect();
    eprintln!("normalised variances (focal, zero x, zero y, roll): {v:?}");
    for (k, x) in v.iter().enumerate() {
        assert!((x - 1.0).abs() < 0.3, "parameter {k}: {x}");
    }
}

#[test]
fn hold_out_residuals_match_the_reference_uncertainty() {
    let (ac, _) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let c = calibrate_autocollimator(&run(&mut rng, &ac, 0.2, 0.002)).unwrap();
    // sigma0 ~ 1 (the reference explains the residuals, 92 dof: 1 +- 0.07).
    assert!((c.sigma0 - 1.0).abs() < 0.25, "{}", c.sigma0);
    let (rms, max, n) = validate_autocollimator(&c.autocollimator, &run(&mut rng, &ac, 0.2, 0.002)).unwrap();
    assert_eq!(n, 49);
    // The hold-out residual is the new run's reference error (0.2") plus the calibration's
    // (a fraction of it): RMS within 0.15-0.3", no point beyond 4.5 sigma.
    assert!(rms > 0.15 * ARCSEC && rms < 0.3 * ARCSEC, "{}", rms / ARCSEC);
    assert!(max < 0.9 * ARCSEC, "{}", max / ARCSEC);
    assert!(c.tilt_sigma_from_calibration_rad < 0.2 * ARCSEC && c.tilt_sigma_from_calibration_rad > 0.0);
    assert!((c.range_rad / ARCSEC - 300.0).abs() < 1e-9);
}

#[test]
fn degenerate_runs_are_refused() {
    let (ac, _) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let pts = run(&mut rng, &ac, 0.2, 0.002);
    assert_eq!(
        calibrate_autocollimator(&pts[..3]).unwrap_err(),
        CalibError::TooFewViews { usable: 3, needed: 4 }
    );
    // One axis only (psi = 0 for every point): the second column is not determined.
    let one_axis: Vec<AcPoint> = pts.iter().filter(|p| p.psi_ref_rad == 0.0).copied().collect();
    assert_eq!(calibrate_autocollimator(&one_axis).unwrap_err(), CalibError::Singular);
    let mut bad = pts.clone();
    bad[4].spot_px[0] = f64::NAN;
    assert!(matches!(
        calibrate_autocollimator(&bad),
        Err(CalibError::BadView { view: 4, .. })
    ));
    bad[4].spot_px[0] = 1.0;
    bad[5].u_ref_rad = 0.0;
    assert!(matches!(
        calibrate_autocollimator(&bad),
        Err(CalibError::BadView { view: 5, .. })
    ));
}

/// A 7 x 7 run over +-600 arcsec of a channel whose bundle direction has the radial cubic term
/// `kappa s' |s'|^2` (`s' = (s - z) / f`): the spots solved from the model by fixed point.
fn cubic_run(rng: &mut ChaCha8Rng, ac: &Autocollimator, kappa: f64, u_ref_arcsec: f64) -> Vec<AcPoint> {
    let e = Normal::new(0.0, u_ref_arcsec * ARCSEC).unwrap();
    let ci = ac.coupling.try_inverse().unwrap();
    let mut out = Vec::new();
    for i in -3..=3 {
        for j in -3..=3 {
            let (th, ps) = (i as f64 * 200.0 * ARCSEC, j as f64 * 200.0 * ARCSEC);
            let n = normal_from_tilts(th + e.sample(rng), ps + e.sample(rng));
            let u = n * (2.0 * n.z) - acv_core::math::Vec3::z();
            let d = Vector2::new(u.x / u.z, u.y / u.z);
            let mut s = ac.zero_px + ci * d * ac.focal_px;
            for _ in 0..8 {
                let sp = (s - ac.zero_px) / ac.focal_px;
                s = ac.zero_px + ci * (d - sp * (kappa * sp.norm_squared())) * ac.focal_px;
            }
            out.push(AcPoint {
                theta_ref_rad: th,
                psi_ref_rad: ps,
                u_ref_rad: u_ref_arcsec * ARCSEC,
                spot_px: [s.x, s.y],
            });
        }
    }
    out
}

#[test]
fn cubic_nonlinearity_is_recovered_only_when_asked() {
    // kappa = 50 moves a tilt at the 600 arcsec edge by 50 (2 x 600")^3 / 2 = 1.0 arcsec, five
    // times the reference's 0.2 arcsec. Over 200 runs the cubic fit's kappa error over its sigma
    // has unit variance (spread of the variance 0.1, bound 3 of those) and its residuals are at
    // the reference's level; the linear fit (the default, which never fits the term) is left
    // with the non-linearity in its residuals. With kappa = 0 the fitted kappa is within 4 sigma
    // of 0.
    use acv_calib::calibrate_autocollimator_cubic;
    let (ac, _) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let kappa = 50.0;
    let n = 200;
    let (mut s2, mut rms_cubic, mut rms_lin, mut edge) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..n {
        let pts = cubic_run(&mut rng, &ac, kappa, 0.2);
        let c = calibrate_autocollimator_cubic(&pts).unwrap();
        let z = (c.kappa - kappa) / c.kappa_std;
        s2 += z * z / n as f64;
        rms_cubic += c.residual_rms_rad / ARCSEC / n as f64;
        edge += c.at_range_rad.0 / ARCSEC / n as f64;
        rms_lin += calibrate_autocollimator(&pts).unwrap().residual_rms_rad / ARCSEC / n as f64;
    }
    println!(
        "kappa: normalised variance {s2:.3}; residual RMS cubic {rms_cubic:.3}, linear {rms_lin:.3} arcsec; edge {edge:.3} arcsec"
    );
    assert!((s2 - 1.0).abs() < 0.3, "normalised variance {s2}");
    assert!((edge - 1.0).abs() < 0.05, "edge effect {edge} arcsec");
    // The reference's 0.2 arcsec per tilt less the 7 fitted of 98 numbers: 0.19 arcsec.
    assert!(rms_cubic < 0.21, "{rms_cubic}");
    assert!(rms_lin > 1.5 * rms_cubic, "{rms_lin} vs {rms_cubic}");
    let pts = cubic_run(&mut rng, &ac, 0.0, 0.2);
    let c = calibrate_autocollimator_cubic(&pts).unwrap();
    assert!(
        (c.kappa / c.kappa_std).abs() < 4.0,
        "kappa {} +- {}",
        c.kappa,
        c.kappa_std
    );
}
