//! Shared set-up of the acv-hal tests: a scaled instrument (same optics at 1/4 of the sensor
//! resolution, so a frame renders and detects in a few ms), the simulated instrument wrapped in
//! the fault injector, and the driver.
#![allow(dead_code)]

use acv_core::autocollimation::Autocollimator;
use acv_core::chessboard::{self, Board};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::Vec3;
use acv_core::nalgebra::Vector2;
use acv_core::pose::Pose;
use acv_core::rotation::{exp_so3, log_so3};
use acv_core::sequence::{
    Artefact, CornerStore, Ending, Measurement, Sequence, SequenceConfig, SequenceError, board_points_mm,
};
use acv_hal::Instrument;
use acv_hal::doubles::SimClock;
use acv_hal::doubles::fault::{FaultPlan, FaultyFocus, FaultyLed, FaultySensor};
use acv_sim::instrument::{SimInstrument, SimSetup, Trajectory};
use acv_sim::{AutocollimatorSpec, BoardScene, CameraSpec, PoseSpec, SpotScene};

/// The instrument's focal length at 3.45 µm pixels, px.
pub const F_FULL_PX: f64 = 50.0 / 3.45e-3;
/// Characterisation uncertainty of each tilt: the paper's 15″ at k = 2.
pub const SIGMA_TILT_ARCSEC: f64 = 7.5;
pub const BOARD: Board = Board::new(9, 6);
pub const SQUARE_MM: f64 = 30.0;

/// The instrument camera scaled by `1/scale` (fewer, larger pixels; same field of view), with
/// k1 = −0.05.
pub fn camera(scale: u32) -> CameraSpec {
    let (w, h) = (2448 / scale, 2048 / scale);
    let mut c = CameraSpec::pinhole(w, h, F_FULL_PX / scale as f64);
    c.intrinsics.k1 = -0.05;
    c
}

/// A pose at `z_mm` with Euler tilts (rx, ry) and roll rz (rad) and a lateral offset.
pub fn pose(z_mm: f64, rx: f64, ry: f64, rz: f64, x_mm: f64, y_mm: f64) -> Pose {
    let r = acv_core::rotation::from_euler_xyz(rx, ry, rz);
    Pose {
        r,
        t_mm: Vec3::new(x_mm, y_mm, z_mm),
    }
}

/// The simulation set-up for `cam`: the board scene (blur 0.8 px, typical 12-bit sensor) and the
/// spot scene on the **true** channel, whose boresight differs from the configured (ideal) one
/// by `boresight_err_rad` (rotation vector).
pub fn setup(cam: &CameraSpec, seed: u64, boresight_err_rad: [f64; 3]) -> SimSetup {
    let mut board = BoardScene::new(
        *cam,
        PoseSpec::facing(5000.0),
        acv_sim::Board::new(BOARD.cols as u32, BOARD.rows as u32, SQUARE_MM),
    );
    board.seed = seed;
    let mut spot = SpotScene::instrument([0.0, 0.0, -1.0]);
    spot.camera = *cam;
    spot.autocollimator = AutocollimatorSpec::new(cam.intrinsics.fx, [cam.intrinsics.cx, cam.intrinsics.cy]);
    spot.autocollimator.boresight_rotation_vector_rad = boresight_err_rad;
    spot.spot_e = 100_000.0;
    let cfg = config(cam);
    SimSetup::new(
        board,
        spot,
        cfg.exposure_ac.as_micros() as u32,
        cfg.exposure_pg.as_micros() as u32,
    )
}

/// The configured instrument: ideal channel (focal = fx, zero at the centre), 4-DOF, single.
pub fn config(cam: &CameraSpec) -> SequenceConfig {
    let ac = Autocollimator::new(cam.intrinsics.fx, Vector2::new(cam.intrinsics.cx, cam.intrinsics.cy));
    SequenceConfig::new(cam.intrinsics, ac, SIGMA_TILT_ARCSEC / ARCSEC_PER_RAD)
}

/// The driver over the simulated instrument, every part behind the fault injector.
pub type SimDriver = Instrument<
    FaultySensor<acv_sim::instrument::SimSensor>,
    FaultyLed<acv_sim::instrument::SimLed>,
    FaultyFocus<acv_sim::instrument::SimFocus>,
    SimClock,
    SimClock,
>;

pub fn driver(sim: &SimInstrument, plan: &FaultPlan) -> SimDriver {
    let clock = sim.clock();
    Instrument::new(
        FaultySensor::new(sim.sensor(), plan.clone(), Some(clock.clone())),
        FaultyLed::new(sim.led(), plan.clone()),
        FaultyFocus::new(sim.focus(), plan.clone()),
        clock.clone(),
        clock,
    )
}

/// Storage and points for one sequence on a `w × h` frame.
pub struct Storage {
    pub scratch: Vec<f32>,
    pub corners: CornerStore<54>,
    pub points: [[f64; 3]; 54],
    pub frame: Vec<u16>,
}

impl Storage {
    pub fn new(w: u32, h: u32) -> Self {
        let mut points = [[0.0; 3]; 54];
        board_points_mm(BOARD, SQUARE_MM, &mut points).unwrap();
        Storage {
            scratch: vec![0.0; chessboard::scratch_len(w as usize, h as usize)],
            corners: CornerStore::default(),
            points,
            frame: vec![0; (w * h) as usize],
        }
    }
}

/// Run one sequence with `cfg` over the simulated instrument behind `plan`; every measurement
/// is collected (continuous mode stops after `max` of them).
pub fn run(sim: &SimInstrument, plan: &FaultPlan, cfg: SequenceConfig, max: usize) -> (Ending, Vec<Measurement>) {
    run_board(sim, plan, cfg, BOARD, Vec3::new(0.0, 0.0, -1.0), max)
}

/// [`run`] for an artefact `board` (at most 54 corners) with a configured mirror normal.
pub fn run_board(
    sim: &SimInstrument,
    plan: &FaultPlan,
    cfg: SequenceConfig,
    board: Board,
    normal_artefact: Vec3,
    max: usize,
) -> (Ending, Vec<Measurement>) {
    let f = sim.sensor();
    let fmt = acv_hal::ImageSensor::format(&f);
    let mut st = Storage::new(fmt.width, fmt.height);
    let n = board_points_mm(board, SQUARE_MM, &mut st.points).unwrap();
    let artefact = Artefact {
        board,
        points_mm: &st.points[..n],
        normal_artefact,
    };
    let mut seq = Sequence::new(cfg, artefact, st.corners.buffers(&mut st.scratch)).expect("valid configuration");
    let mut drv = driver(sim, plan);
    let mut out = Vec::new();
    let ending = drv.run(&mut seq, &mut st.frame, |m| {
        out.push(*m);
        if out.len() >= max {
            std::ops::ControlFlow::Break(())
        } else {
            std::ops::ControlFlow::Continue(())
        }
    });
    (ending, out)
}

/// Single measurement: the result.
pub fn measure(sim: &SimInstrument, plan: &FaultPlan, cfg: SequenceConfig) -> Result<Measurement, SequenceError> {
    match run(sim, plan, cfg, 1) {
        (Ending::Failed(e), _) => Err(e),
        (_, m) => m.first().copied().ok_or(SequenceError::Stopped),
    }
}

/// Errors of an estimate against the truth in frame A (`t` mm, δ rad about camera axes) and
/// frame B (`C` mm, ω rad about artefact axes), order tx, ty, tz, rx, ry, rz.
pub fn errors(est: &Pose, truth: &Pose) -> ([f64; 6], [f64; 6]) {
    let dt = est.t_mm - truth.t_mm;
    let d = log_so3(&(est.r * truth.r.transpose()));
    let dc = est.camera_centre_mm() - truth.camera_centre_mm();
    let w = log_so3(&(est.r.transpose() * truth.r));
    ([dt.x, dt.y, dt.z, d.x, d.y, d.z], [dc.x, dc.y, dc.z, w.x, w.y, w.z])
}

/// Exact tilts of the true mirror normal (camera frame, no boresight).
pub fn true_tilts(n_c: &Vec3) -> (f64, f64) {
    acv_core::autocollimation::tilts_from_normal(n_c)
}

pub fn rotvec_pose(rv: [f64; 3], t: [f64; 3]) -> Pose {
    Pose {
        r: exp_so3(&Vec3::from(rv)),
        t_mm: Vec3::from(t),
    }
}

pub fn still(p: Pose) -> impl Trajectory {
    acv_sim::instrument::Still(p)
}
