//! Image views and the spot finder: construction errors, regions of interest, every typed
//! failure of the finder, robustness to hot pixels, the quality figures, the Cramér–Rao bound
//! against its closed-form limits, and the mirror normal and tilts.

mod spot_synth;

use acv_core::autocollimation::{Autocollimator, normal_from_tilts};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::image::{ImageError, ImageU8, ImageU16, ImageView, MAX_DIMENSION, Roi};
use acv_core::spot::{
    GaussianSpot, NoiseModel, SpotConfig, SpotError, estimate_background, find_spot, gaussian_spot_crb,
};
use nalgebra::Vector2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use spot_synth::{Sensor, TrueSpot, frame_u8, frame_u16};

const SENSOR: Sensor = Sensor {
    black_dn: 8.0,
    background_dn: 14.0,
    read_dn: 1.2,
    gain_dn_per_e: 0.3,
    bits: 8,
};

fn spot(x: f64, y: f64, flux_dn: f64, sigma: f64) -> TrueSpot {
    TrueSpot { x, y, flux_dn, sigma }
}

fn find_u8(
    w: usize,
    h: usize,
    spots: &[TrueSpot],
    seed: u64,
    cfg: &SpotConfig,
) -> Result<acv_core::spot::Spot, SpotError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let buf = frame_u8(w, h, w + 3, &SENSOR, spots, &mut rng);
    let img = ImageView::new(&buf, w, h, w + 3).unwrap();
    find_spot(&img, cfg)
}

// ---------------------------------------------------------------------------------------------
// Image views

#[test]
fn view_constructor_errors() {
    let buf = [0u8; 100];
    assert_eq!(ImageU8::new(&buf, 0, 5, 10).unwrap_err(), ImageError::Empty);
    assert_eq!(ImageU8::new(&buf, 5, 0, 10).unwrap_err(), ImageError::Empty);
    assert_eq!(
        ImageU8::new(&buf, MAX_DIMENSION + 1, 1, MAX_DIMENSION + 1).unwrap_err(),
        ImageError::TooLarge
    );
    assert_eq!(
        ImageU8::new(&buf, 10, 5, 9).unwrap_err(),
        ImageError::StrideTooSmall { stride: 9, width: 10 }
    );
    // (h - 1) · stride + width: the last row need not carry its padding.
    assert!(ImageU8::new(&buf, 10, 10, 10).is_ok());
    assert!(ImageU8::new(&buf[..94], 4, 10, 10).is_ok());
    assert_eq!(
        ImageU8::new(&buf[..93], 4, 10, 10).unwrap_err(),
        ImageError::BufferTooSmall { needed: 94, got: 93 }
    );
    assert!(matches!(
        ImageU8::new(&buf, 2, 3, usize::MAX).unwrap_err(),
        ImageError::BufferTooSmall { .. }
    ));
    let buf16 = [0u16; 100];
    assert_eq!(
        ImageU16::from_stride_bytes(&buf16, 4, 4, 21).unwrap_err(),
        ImageError::StrideNotAligned {
            stride_bytes: 21,
            pixel_bytes: 2
        }
    );
    let v = ImageU16::from_stride_bytes(&buf16, 4, 4, 20).unwrap();
    assert_eq!(v.stride(), 10);
    assert_eq!(v.max_value(), 65535);
    assert_eq!(v.with_bits(12).unwrap().max_value(), 4095);
    assert_eq!(v.with_bits(0).unwrap_err(), ImageError::InvalidBitDepth);
    assert_eq!(v.with_bits(17).unwrap_err(), ImageError::InvalidBitDepth);
    let v8 = ImageU8::packed(&buf, 10, 10).unwrap();
    assert_eq!(v8.with_bits(9).unwrap_err(), ImageError::InvalidBitDepth);
    for e in [
        ImageError::Empty,
        ImageError::TooLarge,
        ImageError::RoiOutOfBounds,
        ImageError::BufferTooSmall { needed: 2, got: 1 },
    ] {
        assert!(!e.to_string().is_empty());
    }
}

#[test]
fn view_rows_and_regions_of_interest() {
    // 5 × 4 image in a stride of 7, padding 0xEE.
    let mut buf = vec![0xEEu8; 7 * 3 + 5];
    for y in 0..4 {
        for x in 0..5 {
            buf[y * 7 + x] = (10 * y + x) as u8;
        }
    }
    let v = ImageU8::new(&buf, 5, 4, 7).unwrap();
    assert_eq!(v.row(2), &[20, 21, 22, 23, 24]);
    assert!(v.row(4).is_empty());
    assert_eq!(v.get(4, 3), Some(34));
    assert_eq!(v.get(5, 0), None);
    assert_eq!(v.rows().count(), 4);
    let r = v.roi(Roi::new(1, 1, 3, 2)).unwrap();
    assert_eq!((r.width(), r.height(), r.origin()), (3, 2, (1, 1)));
    assert_eq!(r.row(0), &[11, 12, 13]);
    assert_eq!(r.row(1), &[21, 22, 23]);
    let rr = r.roi(Roi::new(2, 1, 1, 1)).unwrap();
    assert_eq!(rr.origin(), (3, 2));
    assert_eq!(rr.get(0, 0), Some(23));
    for bad in [
        Roi::new(0, 0, 0, 1),
        Roi::new(0, 0, 6, 1),
        Roi::new(5, 0, 1, 1),
        Roi::new(0, 3, 1, 2),
        Roi::new(usize::MAX, 0, 2, 1),
        Roi::new(1, 1, usize::MAX, 1),
    ] {
        assert_eq!(v.roi(bad).unwrap_err(), ImageError::RoiOutOfBounds, "{bad:?}");
    }
}

#[test]
fn background_of_u8_and_u16_frames() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let buf = frame_u8(300, 200, 300, &SENSOR, &[], &mut rng);
    let b = estimate_background(&ImageU8::packed(&buf, 300, 200).unwrap());
    // Expected: variance read² + gain · (bg − black) + 1/12.
    let expected = (1.2f64 * 1.2 + 0.3 * 6.0 + 1.0 / 12.0).sqrt();
    assert!((b.level_dn - 14.0).abs() < 0.15, "{b:?}");
    assert!((b.noise_dn / expected - 1.0).abs() < 0.05, "{b:?} vs {expected}");
    let s16 = Sensor {
        black_dn: 2000.0,
        background_dn: 3000.0,
        read_dn: 12.0,
        gain_dn_per_e: 2.0,
        bits: 16,
    };
    let buf = frame_u16(300, 200, 300, &s16, &[], &mut rng);
    let b = estimate_background(&ImageU16::packed(&buf, 300, 200).unwrap());
    let expected = (144.0f64 + 2000.0 + 1.0 / 12.0).sqrt();
    assert!((b.level_dn - 3000.0).abs() < 2.0, "{b:?}");
    assert!((b.noise_dn / expected - 1.0).abs() < 0.05, "{b:?} vs {expected}");
    // A constant frame: noise at the quantisation floor, never zero.
    let flat = vec![77u16; 1000];
    let b = estimate_background(&ImageU16::packed(&flat, 40, 25).unwrap());
    assert!(
        (b.level_dn - 77.0).abs() < 0.5 && b.noise_dn > 0.28 && b.noise_dn < 0.5,
        "{b:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// The finder's success path

#[test]
fn quality_figures_match_the_truth() {
    let truth = spot(40.3, 37.8, 3000.0, 1.7);
    let s = find_u8(80, 76, &[truth], 5, &SpotConfig::default()).unwrap();
    let (ux, uy) = s.uncertainty_px();
    assert!(
        (s.x_px - truth.x).abs() < 4.0 * ux && (s.y_px - truth.y).abs() < 4.0 * uy,
        "{s:?}"
    );
    assert!((s.width_px / truth.sigma - 1.0).abs() < 0.05, "{s:?}");
    assert!((s.flux_dn / truth.flux_dn - 1.0).abs() < 0.03, "{s:?}");
    assert!((s.background_dn - SENSOR.background_dn).abs() < 0.3, "{s:?}");
    let peak = truth.flux_dn / (2.0 * std::f64::consts::PI * truth.sigma * truth.sigma);
    assert!((s.peak_dn / peak - 1.0).abs() < 0.08, "{s:?}");
    assert!((s.snr - s.peak_dn / s.noise_dn).abs() < 1e-9);
    assert!(
        s.gain_estimated && s.gain_dn_per_e > 0.1 && s.gain_dn_per_e < 0.6,
        "{s:?}"
    );
    assert!(s.reduced_chi2 > 0.7 && s.reduced_chi2 < 1.4, "{s:?}");
    assert!(s.pixels_fitted > 100 && s.iterations > 0);
    assert!(s.var_x_px2 > 0.0 && s.var_y_px2 > 0.0 && s.cov_xy_px2.abs() < s.var_x_px2);
}

/// A wide spot whose peak barely clears the threshold: the start width (from the few pixels
/// above it) is far too small, and the fit widens its window to what the fitted width asks for.
#[test]
fn faint_wide_spot_gets_a_wider_window() {
    let truth = spot(60.4, 55.3, 2100.0, 4.0);
    let s = find_u8(120, 110, &[truth], 13, &SpotConfig::default()).unwrap();
    let (ux, uy) = s.uncertainty_px();
    assert!((s.width_px / truth.sigma - 1.0).abs() < 0.1, "{s:?}");
    assert!(
        (s.x_px - truth.x).abs() < 4.0 * ux && (s.y_px - truth.y).abs() < 4.0 * uy,
        "{s:?}"
    );
    assert!(s.pixels_fitted >= 31 * 31, "{s:?}");
}

#[test]
fn region_of_interest_reports_full_frame_coordinates() {
    let truth = spot(130.6, 71.2, 2500.0, 1.6);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (w, h) = (200, 120);
    let buf = frame_u8(w, h, w, &SENSOR, &[truth], &mut rng);
    let full = ImageU8::packed(&buf, w, h).unwrap();
    let a = find_spot(&full, &SpotConfig::default()).unwrap();
    let roi = full.roi(Roi::new(100, 40, 64, 60)).unwrap();
    let b = find_spot(&roi, &SpotConfig::default()).unwrap();
    let (ux, uy) = a.uncertainty_px();
    // Same pixels, (nearly) the same background: the same centre in full-frame coordinates.
    assert!(
        (a.x_px - b.x_px).abs() < 0.2 * ux && (a.y_px - b.y_px).abs() < 0.2 * uy,
        "{a:?}\n{b:?}"
    );
    assert!((b.x_px - truth.x).abs() < 4.0 * ux);
}

#[test]
fn hot_pixels_and_a_faint_ghost_are_ignored() {
    let truth = spot(61.4, 52.7, 3000.0, 1.8);
    let ghost = spot(20.0, 20.0, 250.0, 1.8);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (w, h) = (128, 100);
    let mut buf = frame_u8(w, h, w, &SENSOR, &[truth, ghost], &mut rng);
    // 60 isolated hot pixels, none within the spot's fit window.
    let mut placed = 0;
    let mut k = 0u64;
    while placed < 60 {
        k += 1;
        let x = ((k * 7919) % w as u64) as usize;
        let y = ((k * 104_729 + 13) % h as u64) as usize;
        if (x as f64 - truth.x).abs() < 12.0 && (y as f64 - truth.y).abs() < 12.0 {
            continue;
        }
        buf[y * w + x] = 250;
        placed += 1;
    }
    let s = find_spot(&ImageU8::packed(&buf, w, h).unwrap(), &SpotConfig::default()).unwrap();
    let (ux, uy) = s.uncertainty_px();
    assert!(
        (s.x_px - truth.x).abs() < 4.0 * ux && (s.y_px - truth.y).abs() < 4.0 * uy,
        "{s:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// Typed failures

#[test]
fn no_spot() {
    let cfg = SpotConfig::default();
    assert_eq!(find_u8(120, 90, &[], 1, &cfg).unwrap_err(), SpotError::NoSpot);
    // A spot too faint to pass the threshold is no spot either.
    assert_eq!(
        find_u8(120, 90, &[spot(60.0, 45.0, 60.0, 2.0)], 2, &cfg).unwrap_err(),
        SpotError::NoSpot
    );
    let flat = vec![200u8; 64 * 64];
    assert_eq!(
        find_spot(&ImageU8::packed(&flat, 64, 64).unwrap(), &cfg).unwrap_err(),
        SpotError::NoSpot
    );
    let white = vec![255u8; 64 * 64];
    assert_eq!(
        find_spot(&ImageU8::packed(&white, 64, 64).unwrap(), &cfg).unwrap_err(),
        SpotError::NoSpot
    );
}

#[test]
fn several_comparable_spots() {
    let cfg = SpotConfig::default();
    // Far apart: two coarse regions.
    let far = [spot(30.2, 40.0, 3000.0, 1.5), spot(100.7, 52.3, 2400.0, 1.5)];
    assert_eq!(
        find_u8(140, 90, &far, 3, &cfg).unwrap_err(),
        SpotError::SeveralSpots { count: 2 }
    );
    // Close (12 px): separated at full resolution around the brighter one.
    let close = [spot(60.2, 45.0, 3000.0, 1.5), spot(72.4, 46.1, 2000.0, 1.5)];
    assert_eq!(
        find_u8(140, 90, &close, 4, &cfg).unwrap_err(),
        SpotError::SeveralSpots { count: 2 }
    );
    let three = [
        spot(30.2, 30.0, 3000.0, 1.5),
        spot(100.7, 30.3, 2400.0, 1.5),
        spot(60.0, 70.0, 2000.0, 1.5),
    ];
    assert_eq!(
        find_u8(140, 90, &three, 5, &cfg).unwrap_err(),
        SpotError::SeveralSpots { count: 3 }
    );
    // Merged into one blob (2.5 px apart): with the gain known, the fit's χ² refuses it.
    let merged = [spot(60.0, 45.0, 1800.0, 1.5), spot(62.5, 45.0, 1800.0, 1.5)];
    let strict = SpotConfig {
        gain_dn_per_e: Some(SENSOR.gain_dn_per_e),
        max_reduced_chi2: 2.0,
        ..cfg
    };
    let r = find_u8(140, 90, &merged, 6, &strict);
    assert!(matches!(r, Err(SpotError::BadFit { .. })), "{r:?}");
    // The same χ² limit accepts a single spot.
    assert!(find_u8(140, 90, &[spot(60.0, 45.0, 3000.0, 1.5)], 6, &strict).is_ok());
}

#[test]
fn spot_touching_the_border() {
    let cfg = SpotConfig::default();
    for (x, y) in [
        (1.2, 40.0),
        (40.0, 0.4),
        (118.5, 40.0),
        (40.0, 89.0),
        (-1.0, 30.0),
        (4.0, 40.0),
    ] {
        let e = find_u8(120, 90, &[spot(x, y, 3000.0, 1.8)], 7, &cfg).unwrap_err();
        assert_eq!(e, SpotError::TouchesBorder, "spot at ({x}, {y})");
    }
    // The same spot far enough in is fine.
    assert!(find_u8(120, 90, &[spot(9.0, 40.0, 3000.0, 1.8)], 7, &cfg).is_ok());
}

#[test]
fn saturated_spot() {
    let cfg = SpotConfig::default();
    match find_u8(120, 90, &[spot(60.3, 44.8, 20_000.0, 1.8)], 8, &cfg) {
        Err(SpotError::Saturated { pixels }) => assert!(pixels >= 4, "{pixels}"),
        other => panic!("{other:?}"),
    }
    // A 12-bit sensor clips at 4095 inside a u16 container.
    let s12 = Sensor {
        black_dn: 64.0,
        background_dn: 90.0,
        read_dn: 3.0,
        gain_dn_per_e: 1.0,
        bits: 12,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let buf = frame_u16(100, 80, 100, &s12, &[spot(50.0, 40.0, 200_000.0, 2.0)], &mut rng);
    let img = ImageU16::packed(&buf, 100, 80).unwrap().with_bits(12).unwrap();
    assert!(matches!(find_spot(&img, &cfg), Err(SpotError::Saturated { .. })));
    // A configured saturation level below the spot's peak.
    let low = SpotConfig {
        saturation_dn: Some(100),
        ..cfg
    };
    assert!(matches!(
        find_u8(120, 90, &[spot(60.3, 44.8, 3000.0, 1.8)], 8, &low),
        Err(SpotError::Saturated { .. })
    ));
}

#[test]
fn too_large_and_too_many() {
    let cfg = SpotConfig::default();
    let big = spot(150.0, 150.0, 200_000.0, 16.0);
    assert_eq!(find_u8(300, 300, &[big], 9, &cfg).unwrap_err(), SpotError::TooLarge);
    // A 10 × 10 grid of dots, more regions than the fixed table holds.
    let dots: Vec<TrueSpot> = (0..100)
        .map(|k| {
            spot(
                10.0 + 12.0 * (k % 10) as f64,
                10.0 + 12.0 * (k / 10) as f64,
                1500.0,
                1.2,
            )
        })
        .collect();
    assert_eq!(
        find_u8(130, 130, &dots, 10, &cfg).unwrap_err(),
        SpotError::TooManyRegions
    );
}

#[test]
fn invalid_configuration() {
    let buf = vec![10u8; 32 * 32];
    let img = ImageU8::packed(&buf, 32, 32).unwrap();
    let d = SpotConfig::default();
    for cfg in [
        SpotConfig {
            threshold_sigmas: f64::NAN,
            ..d
        },
        SpotConfig {
            threshold_sigmas: 0.0,
            ..d
        },
        SpotConfig { row_step: 0, ..d },
        SpotConfig { row_step: 9, ..d },
        SpotConfig {
            ambiguity_ratio: 0.0,
            ..d
        },
        SpotConfig {
            window_sigmas: 2.0,
            ..d
        },
        SpotConfig { min_pixels: 0, ..d },
        SpotConfig {
            gain_dn_per_e: Some(-1.0),
            ..d
        },
        SpotConfig {
            saturation_dn: Some(0),
            ..d
        },
        SpotConfig {
            max_reduced_chi2: f64::NAN,
            ..d
        },
    ] {
        assert_eq!(find_spot(&img, &cfg).unwrap_err(), SpotError::InvalidConfig, "{cfg:?}");
    }
    assert!(!SpotError::SeveralSpots { count: 2 }.to_string().is_empty());
}

// ---------------------------------------------------------------------------------------------
// The Cramér–Rao bound

#[test]
fn bound_tends_to_the_closed_forms() {
    // Background-limited: σ_x → √(8π) σ² σ_bg / F for σ ≫ 1 px.
    let (sigma, flux, sb) = (5.0, 50_000.0, 2.0);
    let m = GaussianSpot {
        x_px: 100.3,
        y_px: 80.6,
        flux_dn: flux,
        sigma_px: sigma,
        background_dn: 10.0,
    };
    let read = NoiseModel {
        read_noise_dn: sb,
        gain_dn_per_e: 0.0,
        black_level_dn: 0.0,
        quantisation_dn: 0.0,
    };
    let b = gaussian_spot_crb(&m, &read).unwrap();
    let closed = (8.0 * std::f64::consts::PI).sqrt() * sigma * sigma * sb / flux;
    assert!(
        (b.sigma_x_px / closed - 1.0).abs() < 0.02,
        "{} vs {closed}",
        b.sigma_x_px
    );
    assert!((b.sigma_y_px / b.sigma_x_px - 1.0).abs() < 1e-6);
    // Shot-limited: σ_x → σ / √N_e.
    let shot = NoiseModel {
        read_noise_dn: 1e-3,
        gain_dn_per_e: 2.0,
        black_level_dn: 0.0,
        quantisation_dn: 0.0,
    };
    let m0 = GaussianSpot {
        background_dn: 0.0,
        sigma_px: 4.0,
        ..m
    };
    let b = gaussian_spot_crb(&m0, &shot).unwrap();
    let closed = 4.0 / (flux / 2.0f64).sqrt();
    assert!(
        (b.sigma_x_px / closed - 1.0).abs() < 0.02,
        "{} vs {closed}",
        b.sigma_x_px
    );
    // Invalid models.
    for bad in [
        GaussianSpot { sigma_px: 0.0, ..m },
        GaussianSpot { x_px: f64::NAN, ..m },
    ] {
        assert_eq!(gaussian_spot_crb(&bad, &read).unwrap_err(), SpotError::InvalidModel);
    }
    let no_noise = NoiseModel {
        read_noise_dn: 0.0,
        quantisation_dn: 0.0,
        ..read
    };
    assert_eq!(gaussian_spot_crb(&m, &no_noise).unwrap_err(), SpotError::InvalidModel);
    assert!((m.pixel_mean(100.0, 80.0) - 10.0 - flux * 0.0063).abs() < flux * 0.0005);
}

// ---------------------------------------------------------------------------------------------
// Mirror normal and tilts

#[test]
fn mirror_normal_and_tilts_from_the_spot() {
    let ac = Autocollimator::new(2000.0, Vector2::new(150.0, 110.0));
    let (theta, psi) = (40.0 / ARCSEC_PER_RAD, -25.0 / ARCSEC_PER_RAD);
    let n = normal_from_tilts(theta, psi);
    let at = ac.spot_from_normal(&n).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let (w, h) = (300, 220);
    let buf = frame_u8(w, h, w, &SENSOR, &[spot(at.x, at.y, 3000.0, 1.6)], &mut rng);
    let s = find_spot(&ImageU8::packed(&buf, w, h).unwrap(), &SpotConfig::default()).unwrap();
    let m = ac.reading(&s.centre(), &s.covariance()).unwrap();
    assert!((m.normal_camera.norm() - 1.0).abs() < 1e-12);
    // Near zero the tilt is the offset over 2f, and so is its uncertainty.
    let (ux, uy) = s.uncertainty_px();
    assert!((m.sigma_theta_rad / (ux / 4000.0) - 1.0).abs() < 1e-3, "{m:?}");
    assert!((m.sigma_psi_rad / (uy / 4000.0) - 1.0).abs() < 1e-3, "{m:?}");
    assert!((m.theta_rad - theta).abs() < 4.0 * m.sigma_theta_rad, "{m:?}");
    assert!((m.psi_rad - psi).abs() < 4.0 * m.sigma_psi_rad, "{m:?}");
    // The normal's covariance is rank 2 (no variance along the normal itself).
    let along = m.normal_camera.transpose() * m.normal_covariance * m.normal_camera;
    assert!(along[(0, 0)].abs() < 1e-6 * m.normal_covariance.trace());
    // An invalid channel is reported by the geometry's own error.
    let bad = Autocollimator::new(-1.0, Vector2::new(0.0, 0.0));
    assert!(bad.reading(&s.centre(), &s.covariance()).is_err());
}
