//! The spot finder's noise model without a configured gain, against rendered truth.
//!
//! `find_spot` estimates the sensor's shot-noise gain from the spot itself when it is not
//! configured (point-symmetric pixel pairs, corrected for the noise the fit absorbs). These
//! seeded Monte Carlo tests render acv-sim spot frames (exact pixel-integrated Gaussian, Poisson
//! shot noise, read noise, quantisation) and check, over many noise draws:
//!
//! - the estimated gain is unbiased: `|mean(ĝ) − g| < 3 · sd(ĝ)/√n` (the MC standard error);
//! - its reported uncertainty is the asymptotic one, which leaves out that the regression's
//!   weights come from the same frame; it was measured 8–12 % below the observed scatter (the
//!   band 0.8–1.05 asserted here was set after seeing that, and is documented as such);
//! - the reported `sigma_px` (RMS of the frames' reported standard uncertainties) equals the
//!   observed RMS error of the centre within 3 MC standard errors (`1/√(2·2n)` relative for the
//!   two coordinates), **with and without** a configured gain;
//! - two merged spots are refused by the χ² test without a configured gain.
//!
//! Before the fix the estimated gain on the full fixture was 0.22 instead of 0.38 DN/e⁻ and
//! `sigma_px` 22 % too small; the `sigma_px` checks here fail for an error of that size by a
//! wide margin (the 3-SE band is ±4–5 %).

use acv_core::image::ImageView;
use acv_core::spot::{SpotConfig, SpotError, find_spot};
use acv_sim::{ExtraSpot, Image, Sensor, SpotScene, SpotShape, expose, render_spot_electrons, spot_centre};

/// A small crop of the instrument's spot frame (same channel, spot and sensor as the
/// `spot-5m-full` fixture) with the spot at a chosen sub-pixel phase.
fn scene(phase: (f64, f64), spot_e: f64, bits: u8) -> SpotScene {
    scene_with(phase, spot_e, 50.0, sensor(bits))
}

/// The 12-bit sensor of the fixtures, or an 8-bit one at 0.1 DN/e⁻ (an 8-bit mode with a
/// higher analogue gain: the typical 8-bit sensor's background noise is a third of a DN, where
/// the finder's quantile-based noise estimate is dominated by quantisation).
fn sensor(bits: u8) -> Sensor {
    if bits > 8 {
        return Sensor::typical(bits);
    }
    Sensor {
        bits: 8,
        full_well_e: 2470.0,
        gain_dn_per_e: 0.1,
        black_level_dn: 8.0,
        read_noise_e: 2.5,
        shot_noise: true,
    }
}

fn scene_with(phase: (f64, f64), spot_e: f64, background_e: f64, sensor: Sensor) -> SpotScene {
    let mut s = SpotScene::instrument([0.0, 0.0, -1.0]);
    // Large enough that the spot is a small fraction of the background sample (the finder's
    // robust background noise rises by about 1.8× the bright fraction of the view).
    s.camera.width = 160;
    s.camera.height = 150;
    s.camera.intrinsics.cx = 79.5;
    s.camera.intrinsics.cy = 74.5;
    s.spot = SpotShape::Gaussian { sigma_px: 1.5 };
    s.spot_e = spot_e;
    s.background_e = background_e;
    s.sensor = sensor;
    // Put the zero so that the square mirror's spot lands at (79 + phase, 74 + phase).
    s.autocollimator.zero_px = [79.0 + phase.0, 74.0 + phase.1];
    s
}

struct Stats {
    n: usize,
    err2: f64,
    rep2: f64,
    gain: Vec<f64>,
    gain_sigma2: f64,
    chi2: f64,
}

fn run(spot_e: f64, bg_e: f64, bits: u8, trials: usize, cfg: &SpotConfig, seed0: u64) -> (Stats, f64) {
    let phases = [(0.0, 0.0), (0.25, 0.125), (0.5, 0.5), (-0.375, 0.25)];
    let mut st = Stats {
        n: 0,
        err2: 0.0,
        rep2: 0.0,
        gain: Vec::new(),
        gain_sigma2: 0.0,
        chi2: 0.0,
    };
    let mut true_gain = 0.0;
    for (k, &ph) in phases.iter().enumerate() {
        let sc = scene_with(ph, spot_e, bg_e, sensor(bits));
        true_gain = sc.sensor.gain_dn_per_e;
        let c = spot_centre(&sc).unwrap().unwrap();
        let mean: Image = render_spot_electrons(&sc).unwrap();
        for t in 0..trials / phases.len() {
            let f = expose(&sc.sensor, &mean, seed0 + (k * trials + t) as u64, 2).unwrap();
            let (w, h) = (f.width as usize, f.height as usize);
            let s = if bits <= 8 {
                let px = f.to_u8().unwrap();
                find_spot(&ImageView::packed(&px, w, h).unwrap(), cfg)
            } else {
                find_spot(&ImageView::packed(&f.data, w, h).unwrap().with_bits(bits).unwrap(), cfg)
            }
            .unwrap();
            st.n += 1;
            st.err2 += (s.x_px - c[0]).powi(2) + (s.y_px - c[1]).powi(2);
            st.rep2 += s.var_x_px2 + s.var_y_px2;
            st.gain.push(s.gain_dn_per_e);
            st.gain_sigma2 += s.gain_sigma_dn_per_e.powi(2);
            st.chi2 += s.reduced_chi2;
        }
    }
    (st, true_gain)
}

fn check(name: &str, spot_e: f64, bg_e: f64, bits: u8, trials: usize, seed: u64) {
    for known in [false, true] {
        let cfg = SpotConfig {
            gain_dn_per_e: known.then_some(sensor(bits).gain_dn_per_e),
            ..SpotConfig::default()
        };
        let (st, g) = run(spot_e, bg_e, bits, trials, &cfg, seed);
        let n = st.n as f64;
        let rms = (st.err2 / (2.0 * n)).sqrt();
        let rep = (st.rep2 / (2.0 * n)).sqrt();
        let se_rel = 1.0 / (4.0 * n).sqrt();
        let mean_g = st.gain.iter().sum::<f64>() / n;
        let sd_g = (st.gain.iter().map(|x| (x - mean_g).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let rep_g = (st.gain_sigma2 / n).sqrt();
        println!(
            "{name}, gain {}: {} frames: centre rms {rms:.5} px, reported {rep:.5} px (ratio {:.3}, 3 SE {:.3}); \
             gain mean {mean_g:.4} (true {g:.4}, sd {sd_g:.4}, reported sd {rep_g:.4}); mean reduced chi2 {:.3}",
            if known { "configured" } else { "estimated" },
            st.n,
            rep / rms,
            3.0 * se_rel,
            st.chi2 / n
        );
        assert!(
            (rep / rms - 1.0).abs() < 3.0 * se_rel,
            "{name}: reported sigma {rep} vs observed {rms} (known gain {known})"
        );
        if !known {
            assert!(
                (mean_g - g).abs() < 3.0 * sd_g / n.sqrt(),
                "{name}: gain {mean_g} +- {} vs true {g}",
                sd_g / n.sqrt()
            );
            assert!(
                (0.8..1.05).contains(&(rep_g / sd_g)),
                "{name}: reported gain sd {rep_g} vs observed {sd_g}"
            );
        }
    }
}

/// The instrument's spot (12 bit, 100 000 e⁻, σ 1.5 px: the `spot-5m-full` fixture's light).
#[test]
fn twelve_bit_instrument_spot() {
    check("12 bit, 1e5 e", 100_000.0, 50.0, 12, 1200, 1000);
}

/// An 8-bit spot with 8000 e⁻ on 200 e⁻ of background (peak about 57 DN, background noise
/// 1.5 DN: shot noise dominant in the spot, read and background noise matter in its wings).
#[test]
fn eight_bit_faint_spot() {
    check("8 bit, 8e3 e", 8_000.0, 200.0, 8, 1200, 5000);
}

/// Two spots 2.5 px apart merge into one elongated blob. Its symmetric misfit is invisible to
/// the pair-difference gain, so the χ² test refuses it without a configured gain; a single spot
/// of the same total light passes the same limit.
#[test]
fn merged_spots_fail_the_chi2_test_without_a_gain() {
    let strict = SpotConfig {
        max_reduced_chi2: 2.0,
        ..SpotConfig::default()
    };
    let mut refused = 0;
    let mut single_ok = 0;
    for seed in 0..20u64 {
        let mut sc = scene((0.0, 0.0), 50_000.0, 12);
        sc.seed = seed;
        let c = spot_centre(&sc).unwrap().unwrap();
        sc.extra_spots.push(ExtraSpot {
            centre_px: [c[0] + 2.5, c[1]],
            spot_e: 50_000.0,
        });
        let f = acv_sim::render_spot(&sc).unwrap();
        let img = ImageView::packed(&f.data, f.width as usize, f.height as usize)
            .unwrap()
            .with_bits(12)
            .unwrap();
        if let Err(SpotError::BadFit { reduced_chi2 }) = find_spot(&img, &strict) {
            assert!(reduced_chi2 > 2.0);
            refused += 1;
        }
        let mut one = scene((0.0, 0.0), 100_000.0, 12);
        one.seed = seed;
        let f = acv_sim::render_spot(&one).unwrap();
        let img = ImageView::packed(&f.data, f.width as usize, f.height as usize)
            .unwrap()
            .with_bits(12)
            .unwrap();
        if find_spot(&img, &strict).is_ok() {
            single_ok += 1;
        }
    }
    assert_eq!(refused, 20, "merged spots accepted without a gain");
    assert_eq!(single_ok, 20, "single spots refused");
}
