//! Airy spots: the renderer's pixel integration against a finer reference, the Cramér–Rao bound
//! of the Airy rendering model (`spot_centre_crb`, checked against the core's closed Gaussian
//! bound on a Gaussian scene), and the core's Gaussian ML fit on Airy spots: bias and RMS
//! against the Airy bound, over seeded noise.

use acv_core::image::ImageView;
use acv_core::math::AIRY_J1_ZERO;
use acv_core::spot::{AirySpot, GaussianSpot, NoiseModel, SpotConfig, SpotModel, find_spot, gaussian_spot_crb};
use acv_sim::scene::airy_first_zero_px;
use acv_sim::{Sensor, SpotScene, SpotShape, expose, render_spot_electrons, spot_centre, spot_centre_crb};

/// 633 nm, f/8, 3.45 µm pixels: first zero at 1.79 px (σ of the best Gaussian ≈ 0.42 r₀).
const LAMBDA_UM: f64 = 0.633;
const F_NUMBER: f64 = 8.0;
const PITCH_UM: f64 = 3.45;

fn scene(shape: SpotShape, phase: (f64, f64)) -> SpotScene {
    let mut s = SpotScene::instrument([0.0, 0.0, -1.0]);
    s.camera.width = 96;
    s.camera.height = 96;
    s.camera.intrinsics.cx = 47.5;
    s.camera.intrinsics.cy = 47.5;
    s.autocollimator.zero_px = [47.0 + phase.0, 47.0 + phase.1];
    s.spot = shape;
    // 20 000 e⁻: the Airy peak (F k²/4π = 7 300 e⁻ at r₀ = 1.79 px) stays below full well.
    s.spot_e = 20_000.0;
    s.background_e = 50.0;
    s.sensor = Sensor::typical(12);
    s
}

fn airy() -> SpotShape {
    SpotShape::airy_from_optics(LAMBDA_UM, F_NUMBER, PITCH_UM, 24.0)
}

fn j1_airy(r: f64, k: f64) -> f64 {
    let x = k * r;
    let f = if x < 1e-6 {
        1.0 - x * x / 8.0
    } else {
        2.0 * libm::j1(x) / x
    };
    k * k / (4.0 * std::f64::consts::PI) * f * f
}

#[test]
fn airy_radius_from_optics_and_pixel_integration_converged() {
    let r0 = airy_first_zero_px(LAMBDA_UM, F_NUMBER, PITCH_UM);
    assert!((r0 - 1.21967 * LAMBDA_UM * F_NUMBER / PITCH_UM).abs() < 1e-4);
    let sc = scene(airy(), (0.3, -0.2));
    let c = spot_centre(&sc).unwrap().unwrap();
    let img = render_spot_electrons(&sc).unwrap();
    let k = AIRY_J1_ZERO / r0;
    // Reference: 4 × 4 sub-panels of 16 × 16 Gauss–Legendre points per pixel (the renderer uses
    // one 8 × 8 rule per pixel), inside the exact-ring zone. (A 64 × 64 midpoint reference is
    // itself wrong by h²/24 · ∇²f / f ≈ 5e-5 of the peak here.)
    let (gx, gw) = acv_sim::kernel::gauss_legendre(16);
    let sub = 4;
    let mut worst: f64 = 0.0;
    let peak = img.data.iter().cloned().fold(0.0, f64::max) - sc.background_e;
    for (dx, dy) in [(0i64, 0i64), (1, 0), (1, 1), (2, -1), (0, 3), (-4, 2), (5, 5)] {
        let (x, y) = (47 + dx, 47 + dy);
        let mut s = 0.0;
        for pj in 0..sub {
            for pi in 0..sub {
                for (zy, wy) in gx.iter().zip(&gw) {
                    for (zx, wx) in gx.iter().zip(&gw) {
                        let h = 1.0 / sub as f64;
                        let px = x as f64 - 0.5 + (pi as f64 + 0.5 + 0.5 * zx) * h - c[0];
                        let py = y as f64 - 0.5 + (pj as f64 + 0.5 + 0.5 * zy) * h - c[1];
                        s += wx * wy * 0.25 * h * h * j1_airy((px * px + py * py).sqrt(), k);
                    }
                }
            }
        }
        let reference = sc.spot_e * s + sc.background_e;
        let e = (img.get(x as u32, y as u32) - reference).abs() / peak;
        println!(
            "Airy pixel ({x}, {y}): {:.6} vs {reference:.6}: {e:.1e} of the peak",
            img.get(x as u32, y as u32)
        );
        worst = worst.max(e);
    }
    assert!(worst < 1e-7, "Airy pixel integration error {worst} of the peak");
}

#[test]
fn numerical_bound_equals_the_core_gaussian_bound() {
    let sc = scene(SpotShape::Gaussian { sigma_px: 1.5 }, (0.25, 0.1));
    let c = spot_centre(&sc).unwrap().unwrap();
    let crb = spot_centre_crb(&sc).unwrap();
    let g = sc.sensor.gain_dn_per_e;
    let core = gaussian_spot_crb(
        &GaussianSpot {
            x_px: c[0],
            y_px: c[1],
            flux_dn: sc.spot_e * g,
            sigma_px: 1.5,
            background_dn: sc.sensor.black_level_dn + sc.background_e * g,
        },
        &NoiseModel {
            read_noise_dn: sc.sensor.read_noise_e * g,
            gain_dn_per_e: g,
            black_level_dn: sc.sensor.black_level_dn,
            quantisation_dn: 1.0,
        },
    )
    .unwrap();
    println!("numerical {crb:?} vs core {} {}", core.sigma_x_px, core.sigma_y_px);
    assert!((crb[0] / core.sigma_x_px - 1.0).abs() < 1e-4);
    assert!((crb[1] / core.sigma_y_px - 1.0).abs() < 1e-4);
}

struct McResult {
    rms: f64,
    crb: f64,
    reported: f64,
    se_rel: f64,
    worst_ucl: f64,
    symmetric_ucl: f64,
    worst_mean: f64,
}

/// Seeded Monte Carlo of the core's spot finder with `model` on Airy frames at four sub-pixel
/// phases (two of them symmetric: 0 and ½ in both axes).
fn airy_mc(model: SpotModel, trials: usize) -> McResult {
    let phases = [(0.0, 0.0), (0.25, 0.125), (0.5, 0.5), (-0.375, 0.25)];
    let cfg = SpotConfig {
        gain_dn_per_e: Some(Sensor::typical(12).gain_dn_per_e),
        model,
        ..SpotConfig::default()
    };
    let (mut se2, mut crb2, mut rep2, mut n_all) = (0.0, 0.0, 0.0, 0usize);
    let (mut worst_ucl, mut symmetric_ucl, mut worst_mean): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for (k, &ph) in phases.iter().enumerate() {
        let sc = scene(airy(), ph);
        let c = spot_centre(&sc).unwrap().unwrap();
        let crb = spot_centre_crb(&sc).unwrap();
        let mean = render_spot_electrons(&sc).unwrap();
        let (mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0);
        for t in 0..trials {
            let f = expose(&sc.sensor, &mean, 77 + (k * trials + t) as u64, 2).unwrap();
            let img = ImageView::packed(&f.data, 96, 96).unwrap().with_bits(12).unwrap();
            let s = find_spot(&img, &cfg).unwrap();
            assert_eq!(s.model, model);
            let (ex, ey) = (s.x_px - c[0], s.y_px - c[1]);
            sx += ex;
            sy += ey;
            sxx += ex * ex;
            syy += ey * ey;
            rep2 += s.var_x_px2 + s.var_y_px2;
        }
        let n = trials as f64;
        for (s, ss) in [(sx, sxx), (sy, syy)] {
            let m = s / n;
            let sd = (ss / n - m * m).max(0.0).sqrt();
            let ucl = m.abs() + 3.0 * sd / n.sqrt();
            println!("{model:?} phase {ph:?}: bias {m:+.5} px (sd {sd:.5}, UCL {ucl:.5})");
            if ph.0.abs() % 0.5 == 0.0 && ph.1.abs() % 0.5 == 0.0 {
                symmetric_ucl = symmetric_ucl.max(ucl);
            }
            worst_ucl = worst_ucl.max(ucl);
            worst_mean = worst_mean.max(m.abs());
        }
        se2 += sxx + syy;
        crb2 += n * (crb[0] * crb[0] + crb[1] * crb[1]);
        n_all += trials;
    }
    let r = McResult {
        rms: (se2 / (2 * n_all) as f64).sqrt(),
        crb: (crb2 / (2 * n_all) as f64).sqrt(),
        reported: (rep2 / (2 * n_all) as f64).sqrt(),
        se_rel: 1.0 / (4.0 * n_all as f64).sqrt(),
        worst_ucl,
        symmetric_ucl,
        worst_mean,
    };
    println!(
        "{model:?} fit on Airy (r0 {:.3} px), {} frames: rms {:.5} px, Airy CRB {:.5} px, ratio {:.3} (3 SE {:.3}); \
         reported {:.5} px ({:.3} of the CRB); worst bias UCL {:.5} px",
        airy_first_zero_px(LAMBDA_UM, F_NUMBER, PITCH_UM),
        n_all,
        r.rms,
        r.crb,
        r.rms / r.crb,
        3.0 * r.se_rel,
        r.reported,
        r.reported / r.crb,
        r.worst_ucl
    );
    // No unbiased estimator beats the bound (a failure here means the bound is wrong).
    assert!(
        r.rms / r.crb > 1.0 - 3.0 * r.se_rel,
        "rms {} below the Airy CRB {}",
        r.rms,
        r.crb
    );
    // Zero bias at the symmetric phases, by symmetry of the pattern and of either model.
    assert!(
        r.symmetric_ucl < 0.0015,
        "bias at a symmetric phase: UCL {}",
        r.symmetric_ucl
    );
    r
}

/// The core's Gaussian ML fit on Airy spots. Measured (2400 frames): RMS 1.11× the Airy bound
/// (goal 1.2×: met), but at phases between 0 and ½ the Gaussian model's misfit shifts the centre
/// by up to +0.0045 px (3-sigma UCL 0.0051 px: at the 0.005 px goal, not safely below it) —
/// the reason for [`SpotModel::Airy`]. Asserted: the efficiency goal and the mean bias below the
/// goal.
#[test]
fn gaussian_fit_on_airy_spots_against_the_airy_bound() {
    let r = airy_mc(SpotModel::Gaussian, 600);
    assert!(
        r.rms / r.crb < 1.2,
        "Gaussian fit on Airy spots: {} x CRB",
        r.rms / r.crb
    );
    assert!(r.worst_mean < 0.005, "Gaussian fit bias {}", r.worst_mean);
}

/// The core's Airy ML fit on Airy spots: the goals (RMS within 1.2× of the bound, bias
/// below 0.005 px at the 3-sigma UCL), and its reported uncertainty equals the bound within
/// 10 %.
#[test]
fn airy_fit_on_airy_spots_meets_the_goals() {
    let r = airy_mc(SpotModel::Airy, 600);
    assert!(r.rms / r.crb < 1.2, "Airy fit: {} x CRB", r.rms / r.crb);
    assert!(r.worst_ucl < 0.005, "Airy fit bias UCL {}", r.worst_ucl);
    assert!(
        (r.reported / r.crb - 1.0).abs() < 0.1,
        "reported {} vs CRB {}",
        r.reported,
        r.crb
    );
}

/// The core's Airy model (4 × 4 Gauss–Legendre per pixel) against the renderer's (8 × 8, exact
/// rings): the model error the fit carries, relative to the peak.
#[test]
fn core_airy_model_matches_the_renderer() {
    let mut sc = scene(airy(), (0.3, -0.2));
    sc.background_e = 0.0;
    let c = spot_centre(&sc).unwrap().unwrap();
    let img = render_spot_electrons(&sc).unwrap();
    let m = AirySpot {
        x_px: c[0],
        y_px: c[1],
        flux_dn: sc.spot_e,
        first_zero_radius_px: airy_first_zero_px(LAMBDA_UM, F_NUMBER, PITCH_UM),
        background_dn: 0.0,
    };
    let peak = img.data.iter().cloned().fold(0.0, f64::max);
    let mut worst: f64 = 0.0;
    for y in 40..56 {
        for x in 40..56 {
            worst = worst.max((m.pixel_mean(x as f64, y as f64) - img.get(x, y)).abs() / peak);
        }
    }
    println!("core Airy model vs renderer: {worst:.2e} of the peak");
    assert!(worst < 1e-4, "core Airy model error {worst} of the peak");
}

#[test]
fn bessel_i0e_is_accurate() {
    // I0(1) = 1.2660658777520082 (A&S table 9.8).
    assert!((acv_sim::spot::bessel_i0e(1.0) - 1.266_065_877_752_008_4 * (-1.0f64).exp()).abs() < 1e-15);
    assert_eq!(acv_sim::spot::bessel_i0e(0.0), 1.0);
    // The series and the asymptotic branch meet at 20.
    let (a, b) = (acv_sim::spot::bessel_i0e(20.0), acv_sim::spot::bessel_i0e(20.0 + 1e-12));
    assert!((a - b).abs() < 1e-13 * a, "{a} vs {b}"); // rounding over ~40 series terms
    // e^{-x} I0(x) → 1/√(2πx).
    let x = 1e4;
    assert!(
        (acv_sim::spot::bessel_i0e(x) * (2.0 * std::f64::consts::PI * x).sqrt() - 1.0 - 1.0 / (8.0 * x)).abs() < 1e-9
    );
}

/// Airy ⊗ Gaussian against a brute-force 2-D convolution of the pixel-integrated pure Airy
/// pattern with the Gaussian (128² Gauss–Legendre nodes over ±8σ, each an 8 × 8-point pixel
/// integral of the exact pattern).
#[test]
fn airy_convolved_with_a_gaussian_matches_brute_force() {
    let r0 = airy_first_zero_px(LAMBDA_UM, F_NUMBER, PITCH_UM);
    let sigma = 0.6;
    let shape = SpotShape::Airy {
        first_zero_radius_px: r0,
        window_radius_px: 24.0,
        sigma_px: sigma,
    };
    let mut sc = scene(shape, (0.3, -0.2));
    sc.background_e = 0.0;
    let c = spot_centre(&sc).unwrap().unwrap();
    let img = render_spot_electrons(&sc).unwrap();
    let total: f64 = img.data.iter().sum();
    let mut pure = sc.clone();
    pure.spot = airy();
    let total_pure: f64 = render_spot_electrons(&pure).unwrap().data.iter().sum();
    println!("light: {total} vs pure Airy {total_pure}");
    assert!((total / total_pure - 1.0).abs() < 1e-5);
    let k = AIRY_J1_ZERO / r0;
    let (g8x, g8w) = acv_sim::kernel::gauss_legendre(8);
    let pix = |px: f64, py: f64| {
        let mut s = 0.0;
        for (zy, wy) in g8x.iter().zip(&g8w) {
            for (zx, wx) in g8x.iter().zip(&g8w) {
                let (x, y) = (px + 0.5 * zx, py + 0.5 * zy);
                s += 0.25 * wx * wy * j1_airy((x * x + y * y).sqrt(), k);
            }
        }
        s
    };
    let panels = 16;
    let (lo, hi) = (-8.0 * sigma, 8.0 * sigma);
    let h = (hi - lo) / panels as f64;
    let nodes: Vec<(f64, f64)> = (0..panels)
        .flat_map(|p| {
            let cc = lo + (p as f64 + 0.5) * h;
            g8x.iter()
                .zip(&g8w)
                .map(move |(z, w)| (cc + 0.5 * h * z, 0.5 * h * w))
                .collect::<Vec<_>>()
        })
        .collect();
    let gauss = |d: f64| (-0.5 * d * d / (sigma * sigma)).exp() / ((2.0 * std::f64::consts::PI).sqrt() * sigma);
    let peak = img.data.iter().cloned().fold(0.0, f64::max);
    let mut worst: f64 = 0.0;
    for (dx, dy) in [(0i64, 0i64), (1, 1), (-2, 1), (0, 3)] {
        let (x, y) = (47 + dx, 47 + dy);
        let (px, py) = (x as f64 - c[0], y as f64 - c[1]);
        let mut s = 0.0;
        for &(u, wu) in &nodes {
            for &(v, wv) in &nodes {
                s += wu * wv * gauss(u) * gauss(v) * pix(px - u, py - v);
            }
        }
        let reference = sc.spot_e * s;
        let e = (img.get(x as u32, y as u32) - reference).abs() / peak;
        println!(
            "Airy*Gauss pixel ({x}, {y}): {} vs {reference}: {e:.1e} of the peak",
            img.get(x as u32, y as u32)
        );
        worst = worst.max(e);
    }
    assert!(worst < 1e-6, "Airy ⊗ Gaussian error {worst} of the peak");
}
