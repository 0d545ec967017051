//! The statistical proof of issue 5: over 200 seeded rendered scenes (three distances, random
//! tilts, rolls and lateral offsets, and a random characterisation error of the
//! autocollimator drawn from its stated uncertainty) the measured pose lies within its reported
//! U (k = 2) per DOF, in both frames, for all three modes, and the 4-DOF tilt error within the
//! autocollimator's uncertainty.
//!
//! The pass criterion is a one-sided exact binomial test of H0 "coverage ≥ 95 %": a count of
//! trials inside U is refused when `P(X ≤ count | n = 200, p = 0.95) < α`, with α = 0.01
//! shared over all the checks (Bonferroni). A reported U that is too small fails it. So that an
//! inflated U fails too, the mean of the squared normalised errors `(e/σ)²` must lie within the
//! two-sided `α` quantiles of `χ²(n)/n` (Wilson–Hilferty), widened by the 10 % by which the
//! detector's corner sigma is known to be conservative (docs/front-end.md: reported 1.08× the scatter).
//!
//! The frames are rendered on the instrument's optics with a sensor of 1/4 the resolution
//! (612×512 px of 13.8 µm, f = 3623 px) so the 200 trials take seconds (on all cores, one trial
//! per thread; the draws are made in order first, so the result does not depend on the thread
//! count); every trial runs the
//! full sequence through the driver over the simulated instrument (4-DOF), then the same two
//! frames are replayed through the sequence in 6-DOF and soft mode.

mod instrument_common;

use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::resection::Mode;
use acv_core::sequence::{Artefact, Sequence, SequenceConfig};
use acv_hal::Instrument;
use acv_hal::doubles::SimClock;
use acv_hal::doubles::fault::FaultPlan;
use acv_hal::doubles::ideal::{IdealFocus, IdealLed};
use acv_hal::doubles::replay::{RecordedFrame, ReplaySensor};
use acv_sim::instrument::SimInstrument;
use instrument_common::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;
use rand_distr::{Distribution, Normal};

const TRIALS: usize = 200;
const DISTANCES_MM: [f64; 3] = [3500.0, 5000.0, 6500.0];
const ALPHA: f64 = 0.01;

/// `P(X ≤ k)` for `X ~ Bin(n, p)`.
fn binom_cdf(k: usize, n: usize, p: f64) -> f64 {
    let mut sum = 0.0;
    let mut ln_c = 0.0f64; // ln C(n, 0)
    for i in 0..=k {
        if i > 0 {
            ln_c += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        sum += (ln_c + i as f64 * p.ln() + (n - i) as f64 * (1.0 - p).ln()).exp();
    }
    sum
}

/// Standard normal quantile (Acklam's rational approximation, relative error below 1.2e-9;
/// the coefficients as published).
#[allow(clippy::excessive_precision)]
fn norm_quantile(p: f64) -> f64 {
    let a = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383577518672690e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    let b = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    let c = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    let d = [
        7.784695709041462e-03,
        3.224671290700398e-01,
        2.445134137142996e+00,
        3.754408661907416e+00,
    ];
    let pl = 0.02425;
    if p < pl {
        let q = (-2.0 * p.ln()).sqrt();
        (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5])
            / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0)
    } else if p > 1.0 - pl {
        -norm_quantile(1.0 - p)
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q
            / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0)
    }
}

/// Quantile of `χ²(n)/n` (Wilson–Hilferty).
fn chi2_over_n_quantile(p: f64, n: usize) -> f64 {
    let k = 2.0 / (9.0 * n as f64);
    (1.0 - k + norm_quantile(p) * k.sqrt()).powi(3)
}

#[derive(Default, Clone)]
struct Tally {
    inside: usize,
    n: usize,
    z2: f64,
    worst: f64,
}

impl Tally {
    fn add(&mut self, err: f64, sigma: f64) {
        let z = err / sigma;
        self.n += 1;
        self.z2 += z * z;
        self.worst = self.worst.max(z.abs());
        if err.abs() <= 2.0 * sigma {
            self.inside += 1;
        }
    }
}

struct Trial {
    ac: RecordedFrame,
    pg: RecordedFrame,
    truth: acv_core::pose::Pose,
    n_c: acv_core::math::Vec3,
}

/// Replay the two frames through the sequence in `mode`.
fn replay(trial: &Trial, cfg: SequenceConfig) -> acv_core::sequence::Measurement {
    let clock = SimClock::new(0);
    let sensor = ReplaySensor::new(vec![trial.ac.clone(), trial.pg.clone()], clock.clone()).unwrap();
    let mut st = Storage::new(trial.ac.width, trial.ac.height);
    let artefact = Artefact {
        board: BOARD,
        points_mm: &st.points,
        normal_artefact: acv_core::math::Vec3::new(0.0, 0.0, -1.0),
    };
    let mut seq = Sequence::new(cfg, artefact, st.corners.buffers(&mut st.scratch)).unwrap();
    let mut drv = Instrument::new(
        sensor,
        IdealLed::default(),
        IdealFocus::new(clock.clone(), 2000),
        clock.clone(),
        clock,
    );
    drv.measure(&mut seq, &mut st.frame).expect("replayed measurement")
}

/// One trial's draw: the pose and the channel's calibration error.
struct Draw {
    truth: acv_core::pose::Pose,
    boresight_err_rad: [f64; 3],
}

/// Errors and standard uncertainties of one mode: frame A, frame B.
struct ModeResult {
    ea: [f64; 6],
    sa: [f64; 6],
    eb: [f64; 6],
    sb: [f64; 6],
}

/// One trial's result: per mode the errors and standard uncertainties in frames A and B, and
/// the 4-DOF tilt errors with their sigma.
struct Outcome {
    modes: Vec<ModeResult>,
    tilt_err: [f64; 2],
    tilt_sigma: f64,
}

const MODES: [Mode; 3] = [Mode::FourDof, Mode::SixDof, Mode::Soft];

fn run_trial(trial_no: usize, d: &Draw) -> Outcome {
    let cam = camera(4);
    let sim = SimInstrument::new(
        setup(&cam, 1000 + trial_no as u64, d.boresight_err_rad),
        still(d.truth),
        SimClock::new(1_000_000),
    )
    .unwrap();
    sim.keep_frames(true);
    let plan = FaultPlan::new();
    let m4 = measure(&sim, &plan, config(&cam)).unwrap_or_else(|e| panic!("trial {trial_no}: {e}"));
    assert_eq!(plan.last_led_command(), Some(false));
    let caps = sim.captures();
    let t = Trial {
        ac: caps[0].frame.clone().unwrap(),
        pg: caps[1].frame.clone().unwrap(),
        truth: d.truth,
        n_c: caps[0].mirror_normal_camera,
    };
    // The tilts against the true normal (the channel's calibration error included).
    let (th, ps) = true_tilts(&t.n_c);
    let mut modes = Vec::new();
    for mode in MODES {
        let m = if mode == Mode::FourDof {
            m4
        } else {
            let mut cfg = config(&cam);
            cfg.mode = mode;
            replay(&t, cfg)
        };
        assert_eq!(m.mode(), mode);
        let (ea, eb) = errors(m.pose(), &t.truth);
        let cov = m.covariance();
        let sa: [f64; 6] = std::array::from_fn(|k| cov.frame_a[(k, k)].sqrt());
        let sb: [f64; 6] = std::array::from_fn(|k| cov.frame_b[(k, k)].sqrt());
        modes.push(ModeResult { ea, sa, eb, sb });
    }
    Outcome {
        modes,
        tilt_err: [m4.tilts.theta_rad - th, m4.tilts.psi_rad - ps],
        tilt_sigma: m4.tilts.sigma_used_rad,
    }
}

#[test]
fn reported_uncertainty_covers_the_error() {
    let sigma_cal = SIGMA_TILT_ARCSEC / ARCSEC_PER_RAD;
    let cal = Normal::new(0.0, sigma_cal).unwrap();
    let mut rng = ChaCha12Rng::seed_from_u64(20261213);
    // All draws first (in order), so the trials can run on several threads.
    let draws: Vec<Draw> = (0..TRIALS)
        .map(|trial_no| {
            let z = DISTANCES_MM[trial_no % 3];
            let rx = rng.random_range(-0.005..0.005);
            let ry = rng.random_range(-0.005..0.005);
            let rz = rng.random_range(0.0..std::f64::consts::TAU);
            // Offsets that keep the whole plate in the 612×512 frame at every roll.
            let x = rng.random_range(-0.03..0.03) * z;
            let y = rng.random_range(-0.015..0.015) * z;
            Draw {
                truth: pose(z, rx, ry, rz, x, y),
                boresight_err_rad: [cal.sample(&mut rng), cal.sample(&mut rng), 0.0],
            }
        })
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new((0..TRIALS).map(|_| None).collect::<Vec<Option<Outcome>>>());
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get()).min(4);
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= TRIALS {
                        break;
                    }
                    let o = run_trial(i, &draws[i]);
                    results.lock().unwrap()[i] = Some(o);
                }
            });
        }
    });
    // tallies[mode][frame][dof]
    let mut tallies = vec![vec![vec![Tally::default(); 6]; 2]; 3];
    let mut tilt = [Tally::default(), Tally::default()];
    for o in results
        .into_inner()
        .unwrap()
        .into_iter()
        .map(|o| o.expect("every trial ran"))
    {
        for (mi, ModeResult { ea, sa, eb, sb }) in o.modes.iter().enumerate() {
            for k in 0..6 {
                tallies[mi][0][k].add(ea[k], sa[k]);
                tallies[mi][1][k].add(eb[k], sb[k]);
            }
        }
        tilt[0].add(o.tilt_err[0], o.tilt_sigma);
        tilt[1].add(o.tilt_err[1], o.tilt_sigma);
    }
    let modes = MODES;
    let checks = 3 * 2 * 6 + 2;
    let alpha = ALPHA / checks as f64;
    let mut c_min = 0;
    while binom_cdf(c_min, TRIALS, 0.95) < alpha {
        c_min += 1;
    }
    let lo = chi2_over_n_quantile(alpha / 2.0, TRIALS) / 1.1f64.powi(2);
    let hi = chi2_over_n_quantile(1.0 - alpha / 2.0, TRIALS);
    println!("per check alpha {alpha:.2e}: at least {c_min} of {TRIALS} inside U(k=2); mean z^2 in [{lo:.3}, {hi:.3}]");
    let names = ["tx", "ty", "tz", "rx", "ry", "rz"];
    let mut failures = Vec::new();
    let mut judge = |label: String, t: &Tally| {
        let mz2 = t.z2 / t.n as f64;
        let p = binom_cdf(t.inside, t.n, 0.95);
        println!(
            "{label:<16} inside {:>3}/{}  P(X<=k|95%) {p:.3}  mean z^2 {mz2:.3}  max |z| {:.2}",
            t.inside, t.n, t.worst
        );
        if p < alpha || !(lo..=hi).contains(&mz2) {
            failures.push(label);
        }
    };
    for (mi, mode) in modes.iter().enumerate() {
        for (fi, frame) in ["A", "B"].iter().enumerate() {
            for k in 0..6 {
                judge(format!("{mode:?} {frame} {}", names[k]), &tallies[mi][fi][k]);
            }
        }
    }
    judge("4dof theta".into(), &tilt[0]);
    judge("4dof psi".into(), &tilt[1]);
    assert!(failures.is_empty(), "coverage refused for {failures:?}");
}
