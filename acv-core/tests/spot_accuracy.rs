//! Accuracy of the spot centre against the Cramér–Rao bound, over many seeded noisy frames.
//!
//! Goals (issue 3): centre RMS error within 1.2× the bound, bias under 0.005 px. The bias is
//! checked at fixed subpixel phases (a pixel-locking error averages out over random phases),
//! and the check is on the upper confidence limit `|mean| + 3 · s / √n`, so a pass means the
//! bias is below 0.005 px with high confidence, not merely that the sample mean is. The number
//! of frames per phase is chosen from the bound so that `3 · CRB / √n ≤ 0.002 px` (the test
//! has the power to see a 0.005 px bias). The RMS is
//! compared with the root-mean-square bound of the same frames; it must also not be
//! implausibly *below* the bound (0.85×), which would mean the bound or the test is wrong. The
//! finder's own reported uncertainty (from the noise it measures) must match the bound to 10 %.

mod spot_synth;

use acv_core::image::ImageView;
use acv_core::spot::{GaussianSpot, NoiseModel, SpotConfig, find_spot, gaussian_spot_crb};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use spot_synth::{Sensor, TrueSpot, frame_u8, frame_u16};

/// Subpixel phases `(x, y)` at which the bias is checked.
const PHASES: [(f64, f64); 5] = [(0.0, 0.0), (0.125, 0.375), (0.25, 0.25), (0.375, -0.125), (0.5, 0.5)];

struct Case {
    name: &'static str,
    sensor: Sensor,
    flux_dn: f64,
    sigma: f64,
    sixteen_bit: bool,
    gain_known: bool,
    seed: u64,
}

fn run(case: &Case) {
    let (w, h, stride) = (64usize, 60usize, 72usize);
    let mut rng = ChaCha8Rng::seed_from_u64(case.seed);
    let noise = NoiseModel {
        read_noise_dn: case.sensor.read_dn,
        gain_dn_per_e: case.sensor.gain_dn_per_e,
        black_level_dn: case.sensor.black_dn,
        quantisation_dn: 1.0,
    };
    let cfg = SpotConfig {
        gain_dn_per_e: if case.gain_known {
            Some(case.sensor.gain_dn_per_e)
        } else {
            None
        },
        ..SpotConfig::default()
    };
    let (mut se2, mut crb2, mut rep2, mut n_all) = (0.0, 0.0, 0.0, 0usize);
    let mut worst_bias_ucl: f64 = 0.0;
    let mut iters = 0u32;
    let spot_model = |x: f64, y: f64| GaussianSpot {
        x_px: x,
        y_px: y,
        flux_dn: case.flux_dn,
        sigma_px: case.sigma,
        background_dn: case.sensor.background_dn,
    };
    let crb0 = gaussian_spot_crb(&spot_model(31.0, 29.0), &noise).unwrap().sigma_x_px;
    let trials_per_phase = ((3.0 * crb0 / 0.002).powi(2).ceil() as usize).max(200);
    for (k, &(phx, phy)) in PHASES.iter().enumerate() {
        let (mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..trials_per_phase {
            // Phase fixed; the integer position moves so frames differ in more than the noise.
            let truth = TrueSpot {
                x: 31.0 + phx + (k as f64 - 2.0),
                y: 29.0 + phy - (k as f64 - 2.0),
                flux_dn: case.flux_dn,
                sigma: case.sigma,
            };
            let spot = if case.sixteen_bit {
                let buf = frame_u16(w, h, stride, &case.sensor, &[truth], &mut rng);
                let img = ImageView::new(&buf, w, h, stride)
                    .unwrap()
                    .with_bits(case.sensor.bits)
                    .unwrap();
                find_spot(&img, &cfg)
            } else {
                let buf = frame_u8(w, h, stride, &case.sensor, &[truth], &mut rng);
                let img = ImageView::new(&buf, w, h, stride).unwrap();
                find_spot(&img, &cfg)
            };
            let spot = spot.unwrap_or_else(|e| panic!("{}: {e}", case.name));
            let bound = gaussian_spot_crb(&spot_model(truth.x, truth.y), &noise).unwrap();
            let (ex, ey) = (spot.x_px - truth.x, spot.y_px - truth.y);
            sx += ex;
            sy += ey;
            sxx += ex * ex;
            syy += ey * ey;
            crb2 += bound.sigma_x_px.powi(2) + bound.sigma_y_px.powi(2);
            rep2 += spot.var_x_px2 + spot.var_y_px2;
            iters += spot.iterations;
        }
        let n = trials_per_phase as f64;
        for (s, ss) in [(sx, sxx), (sy, syy)] {
            let mean = s / n;
            let sd = (ss / n - mean * mean).max(0.0).sqrt();
            let ucl = mean.abs() + 3.0 * sd / n.sqrt();
            worst_bias_ucl = worst_bias_ucl.max(ucl);
            println!(
                "{}: phase ({phx:+.3}, {phy:+.3}) bias {mean:+.5} px (sd {sd:.5}, 3-sigma UCL {ucl:.5})",
                case.name
            );
        }
        se2 += sxx + syy;
        n_all += trials_per_phase;
    }
    let rms = (se2 / (2 * n_all) as f64).sqrt();
    let crb = (crb2 / (2 * n_all) as f64).sqrt();
    let rep = (rep2 / (2 * n_all) as f64).sqrt();
    println!(
        "{}: {} frames: rms {rms:.5} px, CRB {crb:.5} px, ratio {:.3}; reported {rep:.5} px ({:.3} of CRB); \
         worst bias UCL {worst_bias_ucl:.5} px; mean LM iterations {:.1}",
        case.name,
        n_all,
        rms / crb,
        rep / crb,
        iters as f64 / n_all as f64
    );
    assert!(rms <= 1.2 * crb, "{}: rms {rms} > 1.2 x CRB {crb}", case.name);
    assert!(
        rms >= 0.85 * crb,
        "{}: rms {rms} implausibly below the CRB {crb}",
        case.name
    );
    assert!(worst_bias_ucl < 0.005, "{}: bias UCL {worst_bias_ucl} px", case.name);
    assert!(
        (rep / crb - 1.0).abs() < 0.10,
        "{}: reported uncertainty {rep} vs CRB {crb}",
        case.name
    );
}

/// A typical 8-bit autocollimation spot: shot-noise dominated, σ = 1.5 px, peak ≈ 140 DN.
#[test]
fn u8_shot_limited_sigma_1_5() {
    run(&Case {
        name: "u8 sigma 1.5, gain known",
        sensor: Sensor {
            black_dn: 8.0,
            background_dn: 14.0,
            read_dn: 1.2,
            gain_dn_per_e: 0.3,
            bits: 8,
        },
        flux_dn: 2000.0,
        sigma: 1.5,
        sixteen_bit: false,
        gain_known: true,
        seed: 1,
    });
}

/// A small spot, σ = 1 px: the pixel-integration of the model matters most here.
#[test]
fn u8_small_spot_sigma_1() {
    run(&Case {
        name: "u8 sigma 1.0, gain known",
        sensor: Sensor {
            black_dn: 8.0,
            background_dn: 14.0,
            read_dn: 1.2,
            gain_dn_per_e: 0.3,
            bits: 8,
        },
        flux_dn: 1000.0,
        sigma: 1.0,
        sixteen_bit: false,
        gain_known: true,
        seed: 2,
    });
}

/// A wide, faint spot with the gain left for the finder to estimate.
#[test]
fn u8_wide_spot_gain_estimated() {
    run(&Case {
        name: "u8 sigma 3.0, gain estimated",
        sensor: Sensor {
            black_dn: 8.0,
            background_dn: 12.0,
            read_dn: 1.5,
            gain_dn_per_e: 0.25,
            bits: 8,
        },
        flux_dn: 6000.0,
        sigma: 3.0,
        sixteen_bit: false,
        gain_known: false,
        seed: 3,
    });
}

/// Read-noise limited (Gaussian noise only, no shot noise), σ = 2 px.
#[test]
fn u8_read_noise_only() {
    run(&Case {
        name: "u8 sigma 2.0, Gaussian noise",
        sensor: Sensor {
            black_dn: 10.0,
            background_dn: 20.0,
            read_dn: 2.5,
            gain_dn_per_e: 0.0,
            bits: 8,
        },
        flux_dn: 2500.0,
        sigma: 2.0,
        sixteen_bit: false,
        gain_known: true,
        seed: 4,
    });
}

/// A 12-bit sensor in `u16` containers, bright spot.
#[test]
fn u16_twelve_bit_sigma_1_8() {
    run(&Case {
        name: "u16/12-bit sigma 1.8, gain known",
        sensor: Sensor {
            black_dn: 64.0,
            background_dn: 90.0,
            read_dn: 3.0,
            gain_dn_per_e: 1.0,
            bits: 12,
        },
        flux_dn: 40_000.0,
        sigma: 1.8,
        sixteen_bit: true,
        gain_known: true,
        seed: 5,
    });
}
