//! `[autocollimator.uncertainty] covariance`: the channel parameters' full 6x6 covariance, as
//! `acv calibrate autocollimator` estimates it, is parsed and validated with typed errors, and
//! `acv measure`'s budget propagates it instead of the independent standard uncertainties.

use std::path::Path;

use acvision::budget::Component;
use acvision::config::SystemConfig;
use acvision::measure::measure;

mod common;
use common::covariance_rows as rows;

const UNC: &str = "focal_px = 7.246376811594203
zero_px = [0.2, 0.2]
roll_arcsec = 30.0
coupling = 0.0001
boresight_sigma_arcsec = [1.0, 1.0, 0.0]";

fn demo() -> (String, std::path::PathBuf) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/measure/demo");
    let text = std::fs::read_to_string(root.join("system.toml")).unwrap();
    assert!(text.contains(UNC), "the demo's [autocollimator.uncertainty] changed");
    (text, root)
}

fn diag(d: [f64; 6]) -> [[f64; 6]; 6] {
    std::array::from_fn(|a| std::array::from_fn(|b| if a == b { d[a] } else { 0.0 }))
}

#[test]
fn the_covariance_is_validated_with_typed_errors() {
    let (text, root) = demo();
    let good = diag([52.5, 0.04, 0.04, 1e-8, 1e-8, 1e-8]);
    let with = |extra: &str| text.replace(UNC, &format!("{UNC}\n{extra}"));
    let cfg = SystemConfig::from_toml(&with(&rows(&good)), &root).unwrap();
    let u = cfg.autocollimator_uncertainty.unwrap();
    assert_eq!(u.channel_covariance().unwrap(), Some(good));
    assert!(u.propagates());
    let mut asym = good;
    asym[0][1] = 0.1;
    let mut not_psd = good;
    not_psd[1][2] = 0.05;
    not_psd[2][1] = 0.05;
    let mut neg = good;
    neg[3][3] = -1e-8;
    let mut large = good;
    large[4][4] = 0.04;
    for (extra, want) in [
        (
            "covariance = [[1.0, 0.0], [0.0, 1.0]]".to_string(),
            "Definition: autocollimator.uncertainty.covariance must be 6x6".to_string(),
        ),
        (
            rows(&asym),
            "autocollimator.uncertainty.covariance is not symmetric at (1, 0)".into(),
        ),
        (
            rows(&not_psd),
            "autocollimator.uncertainty.covariance is not positive semi-definite".into(),
        ),
        (
            rows(&neg),
            "autocollimator.uncertainty.covariance is not positive semi-definite".into(),
        ),
        (
            rows(&large),
            "Range: autocollimator.uncertainty.covariance: the standard uncertainty of parameter 4 is 0.2".into(),
        ),
        (
            rows(&good).replace("5.25e1", "nan"),
            "NonFinite: autocollimator.uncertainty.covariance".into(),
        ),
    ] {
        let e = SystemConfig::from_toml(&with(&extra), &root).unwrap_err().to_string();
        assert!(e.contains(&want), "{extra}: {e}");
    }
    // The coupling carries the channel's roll: the boresight's z may not state it again.
    let t = with(&rows(&good)).replace(
        "boresight_sigma_arcsec = [1.0, 1.0, 0.0]",
        "boresight_sigma_arcsec = [1.0, 1.0, 5.0]",
    );
    let e = SystemConfig::from_toml(&t.replace("roll_arcsec = 30.0\n", ""), &root)
        .unwrap_err()
        .to_string();
    assert!(e.contains("covariance carries the channel's roll"), "{e}");
}

/// The autocollimator component of the demo's 4-DOF (the paper's method) budget under `unc`.
fn component(text: &str, root: &Path, unc: &str) -> [[f64; 6]; 6] {
    let cfg = SystemConfig::from_toml(&text.replace(UNC, unc), root).unwrap();
    let base = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = measure(
        &cfg,
        acv_core::resection::Mode::FourDof,
        &base.join("fixtures/frames/spot-5m-full.png"),
        &base.join("fixtures/frames/board-5m-full.png"),
    )
    .expect("the demo measures");
    let c = o
        .budget
        .component(Component::AutocollimatorCalibration)
        .unwrap()
        .frame_a;
    std::array::from_fn(|a| std::array::from_fn(|b| c[(a, b)]))
}

#[test]
fn the_budget_propagates_the_covariance() {
    let (text, root) = demo();
    let sf = 7.246376811594203f64;
    // A diagonal covariance is the independent standard uncertainties (focal, zero, the two
    // off-diagonal couplings; the roll is left out of both).
    let indep = component(
        &text,
        &root,
        "focal_px = 7.246376811594203\nzero_px = [0.2, 0.3]\ncoupling = 0.0001",
    );
    let d = diag([sf * sf, 0.04, 0.09, 0.0, 1e-8, 1e-8]);
    // The summaries beside the covariance are not propagated again (roll 30 arcsec ignored).
    let full = component(
        &text,
        &root,
        &format!("focal_px = 1.0\nroll_arcsec = 30.0\n{}", rows(&d)),
    );
    for a in 0..6 {
        assert!(indep[a][a] > 0.0);
        let rel = (full[a][a] - indep[a][a]).abs() / indep[a][a];
        // Both are central differences of the same re-solve; coupling_11 follows the determinant
        // in the covariance's steps (a change of c01·c10 ≈ 1e-8 here).
        assert!(rel < 1e-3, "DOF {a}: {} vs {}", full[a][a], indep[a][a]);
    }
    // A correlation changes it as GUM says: fully correlated focal and zero_x give
    // var = var_f + var_zx + 2 cov(f, zx) for each DOF (the sum of the two single-source
    // components plus their cross term, which the single sources give as J_f J_zx s_f s_zx).
    let only_f = component(&text, &root, "focal_px = 7.246376811594203");
    let only_z = component(&text, &root, "zero_px = [0.2, 0.0]");
    let mut c = diag([sf * sf, 0.04, 0.0, 0.0, 0.0, 0.0]);
    c[0][1] = sf * 0.2;
    c[1][0] = sf * 0.2;
    let corr = component(&text, &root, &rows(&c));
    for a in 0..6 {
        // cov(x, y) of two rank-one sources g_f, g_z: var of the sum is (|g_f| ± |g_z|)², the
        // sign that of g_f g_z; so sqrt(var_corr) is |sqrt(var_f) ± sqrt(var_z)|.
        let (vf, vz, vc) = (only_f[a][a], only_z[a][a], corr[a][a]);
        let (plus, minus) = ((vf.sqrt() + vz.sqrt()).powi(2), (vf.sqrt() - vz.sqrt()).powi(2));
        let ok = (vc - plus).abs() <= 1e-3 * plus || (vc - minus).abs() <= 1e-3 * plus;
        assert!(ok, "DOF {a}: {vc} vs {minus}..{plus}");
    }
}
