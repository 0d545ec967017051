//! Arbitrary bytes as a frame for the autocollimation spot finder: size, stride, pixel type, bit
//! depth, region of interest and configuration from the first bytes (see `common`), pixels from
//! the rest. Checks: no panic (overflow checks are on), the view constructors accept exactly the
//! documented inputs, the background estimate is finite and in range, a found spot is finite,
//! inside the frame and has a positive finite variance, and a region of interest gives the same
//! answer as a frame holding only its pixels (shifted by the region's origin).
#![no_main]

mod common;

use acv_core::image::{ImageView, Pixel};
use acv_core::spot::{MAX_FIT_SIDE, SpotConfig, SpotError, estimate_background, find_spot};
use common::{FrameSpec, Reader, Sample};
use libfuzzer_sys::fuzz_target;

/// Configuration bytes: a flags byte (bit 0 clear: the default configuration) and 11 fields.
const CONFIG_BYTES: usize = 12;

fn config(r: &mut Reader<'_>) -> SpotConfig {
    let flags = r.u8();
    let b: [u8; CONFIG_BYTES - 1] = core::array::from_fn(|_| r.u8());
    if flags & 1 == 0 {
        return SpotConfig::default();
    }
    SpotConfig {
        threshold_sigmas: if b[0] == 255 { f64::NAN } else { b[0] as f64 / 8.0 },
        min_contrast_dn: b[1] as f64 / 4.0,
        row_step: b[2] as usize % 10,
        ambiguity_ratio: b[3] as f64 / 200.0,
        min_pixels: u16::from_le_bytes([b[4], b[5]]) as u32 % 10_100,
        window_sigmas: 2.0 + b[6] as f64 / 32.0,
        saturation_dn: (flags & 2 != 0).then_some(u16::from_le_bytes([b[7], b[8]]) as u32),
        gain_dn_per_e: (flags & 4 != 0).then_some(b[9] as f64 / 16.0),
        max_reduced_chi2: if flags & 8 != 0 {
            b[10] as f64 / 4.0
        } else {
            f64::INFINITY
        },
        model: if flags & 16 != 0 {
            acv_core::spot::SpotModel::Airy
        } else {
            acv_core::spot::SpotModel::Gaussian
        },
    }
}

fn check_spot<P: Pixel>(v: &ImageView<'_, P>, cfg: &SpotConfig) -> Result<acv_core::spot::Spot, SpotError> {
    let bg = estimate_background(v);
    let top = (1u32 << P::BITS) as f64;
    assert!(
        bg.level_dn.is_finite() && bg.level_dn >= -0.5 && bg.level_dn <= top,
        "{bg:?}"
    );
    assert!(
        bg.noise_dn.is_finite() && bg.noise_dn > 0.0 && bg.noise_dn <= top,
        "{bg:?}"
    );
    assert!(
        bg.samples >= 1 && bg.samples as usize <= v.width() * v.height(),
        "{bg:?}"
    );

    let r = find_spot(v, cfg);
    if let Ok(s) = &r {
        assert!(cfg.validate().is_ok(), "a spot from an invalid configuration: {cfg:?}");
        // With `ACV_FUZZ_SKIP_KNOWN` only within the half pixel beyond the border that the fit
        // is known to reach (reported, `regressions/spot_finder/centre_outside_frame_*`).
        let margin = if common::check_known() { 0.0 } else { 0.5 };
        assert!(
            common::inside_by(v, s.x_px, s.y_px, margin),
            "spot centre outside the view: {s:?}"
        );
        for (name, x) in [
            ("var_x", s.var_x_px2),
            ("var_y", s.var_y_px2),
            ("width", s.width_px),
            ("flux", s.flux_dn),
        ] {
            assert!(x.is_finite() && x > 0.0, "{name} = {x}: {s:?}");
        }
        assert!(
            s.cov_xy_px2.abs() <= (s.var_x_px2 * s.var_y_px2).sqrt() * (1.0 + 1e-9),
            "{s:?}"
        );
        assert!(
            s.background_dn.is_finite() && s.snr.is_finite() && s.noise_dn > 0.0,
            "{s:?}"
        );
        assert!(!(s.reduced_chi2 > cfg.max_reduced_chi2), "{s:?}");
        assert!(s.pixels_fitted as usize <= MAX_FIT_SIDE * MAX_FIT_SIDE, "{s:?}");
        assert!(s.pixels_fitted as usize <= v.width() * v.height(), "{s:?}");
    }
    r
}

fn run<P: Sample>(spec: &FrameSpec, cfg: &SpotConfig, bytes: &[u8]) {
    let mut buf = Vec::new();
    common::pixels::<P>(spec, bytes, &mut buf);
    let Some(v) = common::view(spec, &buf) else { return };
    let r = check_spot(&v, cfg);

    // A region of interest measures like a frame of its own pixels, shifted by its origin.
    let (ox, oy) = v.origin();
    if (ox, oy) != (0, 0) {
        let copy = common::packed_copy(&v);
        let alone = ImageView::packed(&copy, v.width(), v.height())
            .and_then(|a| a.with_bits(v.bits()))
            .expect("a packed copy of a view is a valid view");
        let ra = check_spot(&alone, cfg);
        match (&r, &ra) {
            (Ok(s), Ok(a)) => {
                let (dx, dy) = (s.x_px - a.x_px - ox as f64, s.y_px - a.y_px - oy as f64);
                assert!(dx.abs() < 1e-9 && dy.abs() < 1e-9, "ROI {s:?} vs alone {a:?}");
                assert_eq!(
                    (s.width_px, s.flux_dn, s.var_x_px2, s.var_y_px2),
                    (a.width_px, a.flux_dn, a.var_x_px2, a.var_y_px2)
                );
            }
            (r, ra) => assert_eq!(r.err(), ra.err(), "ROI at ({ox}, {oy}) vs the same pixels alone"),
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let mut r = Reader::new(data);
    let cfg = config(&mut r);
    let spec = FrameSpec::parse(&mut r);
    let bytes = r.rest();
    if spec.wide {
        run::<u16>(&spec, &cfg, bytes);
    } else {
        run::<u8>(&spec, &cfg, bytes);
    }
});
