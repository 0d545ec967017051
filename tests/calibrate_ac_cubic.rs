//! `acv calibrate autocollimator --cubic`: the channel's radial cubic non-linearity is fitted
//! and reported only when asked; on a linear channel it is not significant.

mod common;

use common::acv;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

#[test]
fn cubic_term_only_when_asked() {
    use acv_core::autocollimation::{Autocollimator, normal_from_tilts};
    use acv_core::nalgebra::Vector2;
    use rand_distr::{Distribution, Normal};
    let ac = Autocollimator::new(14492.75, Vector2::new(1230.4, 1019.7));
    let arcsec = 1.0 / acv_core::conventions::ARCSEC_PER_RAD;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let e = Normal::new(0.0, 0.2 * arcsec).unwrap();
    let mut csv = String::from("theta_ref_arcsec,psi_ref_arcsec,u_ref_arcsec,x_px,y_px\n");
    for i in -3..=3 {
        for j in -3..=3 {
            let (th, ps) = (i as f64 * 200.0, j as f64 * 200.0);
            let s = ac
                .spot_from_normal(&normal_from_tilts(
                    th * arcsec + e.sample(&mut rng),
                    ps * arcsec + e.sample(&mut rng),
                ))
                .unwrap();
            csv.push_str(&format!("{th},{ps},0.2,{},{}\n", s.x, s.y));
        }
    }
    let run = std::env::temp_dir().join(format!("acv-ac-cubic-{}.csv", std::process::id()));
    std::fs::write(&run, csv).unwrap();
    let run = run.to_str().unwrap();
    let cfg = "fixtures/measure/demo/system.toml";
    let args = ["calibrate", "autocollimator", run, "--config", cfg, "--json"];
    let (ok, out, err) = acv(&args);
    assert!(ok, "{err}");
    let j: Value = serde_json::from_str(&out).unwrap();
    assert!(j.get("nonlinearity").is_none(), "fitted without --cubic: {out}");
    let mut with = args.to_vec();
    with.push("--cubic");
    let (ok, out, err) = acv(&with);
    assert!(ok, "{err}");
    let j: Value = serde_json::from_str(&out).unwrap();
    let k = j["nonlinearity"]["kappa"].as_f64().unwrap();
    let s = j["nonlinearity"]["kappa_std"].as_f64().unwrap();
    assert!(s > 0.0 && (k / s).abs() < 4.0, "kappa {k} +- {s} on a linear channel");
    // The term's sigma at the 600 arcsec edge: about 0.2 arcsec / sqrt(49 / 4).
    let edge = j["nonlinearity"]["at_range_std_arcsec"].as_f64().unwrap();
    assert!(edge > 0.02 && edge < 0.2, "{edge}");
    let (ok, text, err) = acv(&with[..with.len() - 2]
        .iter()
        .chain(&["--cubic"])
        .copied()
        .collect::<Vec<_>>());
    assert!(ok, "{err}");
    assert!(
        text.contains("radial cubic non-linearity") && text.contains("not significant"),
        "{text}"
    );
    std::fs::remove_file(run).ok();
}
