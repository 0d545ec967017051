//! Property tests: no input makes the image views or the spot finder panic (the test profile
//! keeps overflow checks on, so an arithmetic overflow would fail here too). Random bytes with
//! random dimensions, strides, bit depths, regions of interest and configurations; and
//! synthetic frames with random spots, which reach the fit and every typed failure.

mod spot_synth;

use acv_core::image::{ImageView, Pixel, Roi};
use acv_core::spot::{
    GaussianSpot, NoiseModel, RegionSearch, SpotConfig, estimate_background, find_regions, find_spot, gaussian_spot_crb,
};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use spot_synth::{Sensor, TrueSpot};

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e3..1e3f64,
        0.0..20.0f64,
        Just(0.0),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-f64::INFINITY),
        Just(f64::MAX),
        Just(1e-300),
    ]
}

fn any_config() -> impl Strategy<Value = SpotConfig> {
    (
        (any_f64(), any_f64(), 0usize..10, any_f64(), 0u32..20),
        (
            any_f64(),
            proptest::option::of(any::<u32>()),
            proptest::option::of(any_f64()),
            any_f64(),
        ),
        any::<bool>(),
    )
        .prop_map(|((ts, mc, rs, ar, mp), (ws, sat, gain, chi), default)| {
            if default {
                return SpotConfig::default();
            }
            SpotConfig {
                threshold_sigmas: ts,
                min_contrast_dn: mc,
                row_step: rs,
                ambiguity_ratio: ar,
                min_pixels: mp,
                window_sigmas: ws,
                saturation_dn: sat,
                gain_dn_per_e: gain,
                max_reduced_chi2: chi,
                model: if ts.to_bits() & 1 == 1 {
                    acv_core::spot::SpotModel::Airy
                } else {
                    acv_core::spot::SpotModel::Gaussian
                },
            }
        })
}

/// `(width, height, stride)`: half of the time arbitrary (mostly refused by the constructor),
/// half of the time fitted to the buffer length so that the finder gets to run.
fn dims(len: usize) -> impl Strategy<Value = (usize, usize, usize)> {
    prop_oneof![
        (
            0usize..160,
            0usize..160,
            prop_oneof![0usize..200, Just(usize::MAX), Just(usize::MAX / 2 + 1)]
        ),
        (1usize..200, 0usize..9).prop_map(move |(w, pad)| {
            let stride = w + pad;
            (w, len / stride, stride)
        }),
    ]
}

fn exercise<P: Pixel>(data: &[P], (w, h, stride): (usize, usize, usize), bits: u8, roi: Roi, cfg: &SpotConfig) {
    let Ok(img) = ImageView::new(data, w, h, stride) else {
        return;
    };
    let img = img.with_bits(bits).unwrap_or(img);
    let _ = estimate_background(&img);
    let _ = find_spot(&img, cfg);
    let _ = find_spot(&img, &SpotConfig::default());
    let search = RegionSearch {
        threshold: bits as u32 * 3,
        level_dn: 1.0,
        row_step: roi.x % 4,
        pair_filter: roi.y.is_multiple_of(2),
        saturation: 200,
    };
    let _ = find_regions(&img, &search);
    if let Ok(sub) = img.roi(roi) {
        assert_eq!(sub.width(), roi.width);
        let _ = sub.get(roi.width, 0);
        let _ = find_spot(&sub, cfg);
    }
}

fn any_roi() -> impl Strategy<Value = Roi> {
    (0usize..170, 0usize..170, 0usize..170, 0usize..170).prop_map(|(x, y, w, h)| Roi::new(x, y, w, h))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn random_u8_frames_never_panic(
        (data, d) in proptest::collection::vec(any::<u8>(), 0..30_000)
            .prop_flat_map(|v| { let n = v.len(); (Just(v), dims(n)) }),
        bits in 0u8..10,
        roi in any_roi(),
        cfg in any_config(),
    ) {
        exercise(&data, d, bits, roi, &cfg);
    }

    #[test]
    fn random_u16_frames_never_panic(
        (data, d) in proptest::collection::vec(any::<u16>(), 0..30_000)
            .prop_flat_map(|v| { let n = v.len(); (Just(v), dims(n)) }),
        bits in 0u8..18,
        roi in any_roi(),
        cfg in any_config(),
    ) {
        exercise(&data, d, bits, roi, &cfg);
    }

    /// Sparse random bytes: mostly dark with a few bright pixels (the finder's regions, not its
    /// background, get exercised).
    #[test]
    fn sparse_bright_pixels_never_panic(
        bright in proptest::collection::vec((0usize..20_000, any::<u8>()), 0..400),
        d in (1usize..150, 1usize..150),
        cfg in any_config(),
    ) {
        let (w, h) = d;
        let mut data = vec![3u8; w * h];
        for (i, v) in bright {
            if let Some(p) = data.get_mut(i) {
                *p = v;
            }
        }
        exercise(&data, (w, h, w), 8, Roi::new(1, 1, w / 2, h / 2), &cfg);
    }

    /// Synthetic spots anywhere (also off the frame), of any width and brightness.
    #[test]
    fn synthetic_spots_never_panic(
        seed in any::<u64>(),
        d in (8usize..120, 8usize..120),
        spots in proptest::collection::vec((-10.0..130.0f64, -10.0..130.0f64, 0.0..1e5f64, 0.2..20.0f64), 0..4),
        sixteen in any::<bool>(),
        cfg in any_config(),
    ) {
        let (w, h) = d;
        let spots: Vec<TrueSpot> = spots
            .into_iter()
            .map(|(x, y, flux_dn, sigma)| TrueSpot { x, y, flux_dn, sigma })
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sensor = Sensor {
            black_dn: 8.0,
            background_dn: 12.0,
            read_dn: 1.5,
            gain_dn_per_e: 0.3,
            bits: if sixteen { 12 } else { 8 },
        };
        if sixteen {
            let data = spot_synth::frame_u16(w, h, w + 1, &sensor, &spots, &mut rng);
            exercise(&data, (w, h, w + 1), 12, Roi::new(2, 2, w / 2, h / 2), &cfg);
        } else {
            let data = spot_synth::frame_u8(w, h, w + 1, &sensor, &spots, &mut rng);
            exercise(&data, (w, h, w + 1), 8, Roi::new(2, 2, w / 2, h / 2), &cfg);
        }
    }

    #[test]
    fn bound_never_panics(
        x in any_f64(), y in any_f64(), f in any_f64(), s in any_f64(), b in any_f64(),
        r in any_f64(), g in any_f64(), k in any_f64(), q in any_f64(),
    ) {
        let spot = GaussianSpot { x_px: x, y_px: y, flux_dn: f, sigma_px: s, background_dn: b };
        let noise = NoiseModel { read_noise_dn: r, gain_dn_per_e: g, black_level_dn: k, quantisation_dn: q };
        if let Ok(bound) = gaussian_spot_crb(&spot, &noise) {
            prop_assert!(bound.sigma_x_px > 0.0 && bound.sigma_y_px > 0.0);
        }
    }
}
