//! The simulated instrument: every capture is rendered by acv-sim from the **true** state of the
//! LED and the focus at that moment and from a scripted artefact trajectory, so the sequence is
//! tested against physics rather than against a script of frames.
//!
//! What a capture shows (decided at the start of its exposure; the pose is the trajectory's at
//! the middle of the exposure, which is also the frame's timestamp; no motion blur):
//!
//! | focus | LED | frame |
//! | --- | --- | --- |
//! | working position, settled | off | the chessboard ([`SimSetup::board`], board electrons ∝ exposure) |
//! | working position, settled | on | the same: at working focus the collimated return is spread over a disc hundreds of px wide, a few e⁻/px against thousands from the board, so it is not rendered |
//! | infinity, settled | on | the autocollimation frame ([`SimSetup::spot`]): the spot of the true mirror normal `R(t)·m_a` through the **true** channel (which may differ from the configured one by a calibration error), spot and ghost electrons ∝ exposure; the board, at infinity focus, is a featureless background |
//! | infinity, settled | off | the same frame without any spot |
//! | moving (not settled) | any | the defocused background only: no spot, no board |
//!
//! Every capture takes its exposure plus the readout time on the shared [`SimClock`]; a focus
//! move takes `focus_move_us` to settle (none when the lens is already there). The noise seed of capture `k` is `seed + k`, so a run is
//! reproducible. The LED and focus parts never fail (wrap them in [`acv_hal::doubles::fault`] for that).
//!
//! It lives in the simulator, not in `acv-hal`, so that the hardware seam stays below the
//! renderer: `acv-hal` defines the traits and the hardware-free doubles, this module implements
//! the traits with frames rendered here.

use std::cell::RefCell;
use std::convert::Infallible;
use std::rc::Rc;

use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::rotation::{exp_so3, log_so3};
use acv_core::sequence::{FocusTarget, Instant};
use acv_frames::Frame;
use acv_hal::doubles::SimClock;
use acv_hal::focus::{self, FocusActuator};
use acv_hal::sensor::{self, ErrorKind, FrameFormat, FrameInfo, ImageSensor};
use embedded_hal::digital::{self, OutputPin};

use crate::{BoardScene, PoseSpec, SpotScene};

/// The artefact's motion: its pose (artefact → camera) at each instant.
pub trait Trajectory {
    /// The pose at `t`.
    fn pose_at(&self, t: Instant) -> Pose;
}

impl<F: Fn(Instant) -> Pose> Trajectory for F {
    fn pose_at(&self, t: Instant) -> Pose {
        self(t)
    }
}

/// A constant pose.
#[derive(Clone, Copy, Debug)]
pub struct Still(pub Pose);

impl Trajectory for Still {
    fn pose_at(&self, _t: Instant) -> Pose {
        self.0
    }
}

/// Constant angular and linear velocity from `pose0` at `t0`: `R(t) = exp(ω Δt) R0`,
/// `t(t) = t0 + v Δt` (both in the camera frame).
#[derive(Clone, Copy, Debug)]
pub struct Uniform {
    /// The pose at `t0`.
    pub pose0: Pose,
    /// The reference instant.
    pub t0: Instant,
    /// Angular velocity about the camera axes, rad/s.
    pub omega_rad_per_s: Vec3,
    /// Velocity of the artefact origin in the camera frame, mm/s.
    pub v_mm_per_s: Vec3,
}

impl Trajectory for Uniform {
    fn pose_at(&self, t: Instant) -> Pose {
        let dt_s = (t.as_micros() as f64 - self.t0.as_micros() as f64) * 1e-6;
        Pose {
            r: exp_so3(&(self.omega_rad_per_s * dt_s)) * self.pose0.r,
            t_mm: self.pose0.t_mm + self.v_mm_per_s * dt_s,
        }
    }
}

/// What the simulated instrument looks like.
#[derive(Clone, Debug)]
pub struct SimSetup {
    /// The photogrammetry scene: camera, board, blur, sensor (its pose is replaced by the
    /// trajectory's, its `exposure_e` by `board_e_per_us ·` exposure, its seed per capture).
    pub board: BoardScene,
    /// The autocollimation scene: the **true** channel, spot shape, background, ghosts
    /// (`extra_spots`), sensor (its normal is replaced by `R(t)·m_a`, `spot_e` by
    /// `spot_e_per_us ·` exposure, the ghosts' electrons scaled alike). Same size as `board`.
    pub spot: SpotScene,
    /// The true mirror normal in the artefact frame.
    pub mirror_normal_artefact: Vec3,
    /// Board electrons (reflectance 1) per µs of exposure.
    pub board_e_per_us: f64,
    /// Spot electrons per µs of exposure (LED on).
    pub spot_e_per_us: f64,
    /// Time a focus move takes to settle, µs.
    pub focus_move_us: u64,
    /// Readout time after each exposure, µs.
    pub readout_us: u64,
    /// Noise seed of the first capture.
    pub seed: u64,
}

impl SimSetup {
    /// A setup whose scenes' electrons are reached at the given exposures; 5 ms focus moves,
    /// 10 ms readout, the board scene's mirror normal (or `(0, 0, -1)`) and seed.
    pub fn new(board: BoardScene, spot: SpotScene, exposure_ac_us: u32, exposure_pg_us: u32) -> Self {
        let m = board.mirror.as_ref().map_or([0.0, 0.0, -1.0], |m| m.normal_a);
        SimSetup {
            board_e_per_us: board.exposure_e / exposure_pg_us.max(1) as f64,
            spot_e_per_us: spot.spot_e / exposure_ac_us.max(1) as f64,
            seed: board.seed,
            board,
            spot,
            mirror_normal_artefact: Vec3::from(m).normalize(),
            focus_move_us: 5_000,
            readout_us: 10_000,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Lens {
    At(FocusTarget),
    Moving { to: FocusTarget, done: Instant },
}

/// One capture as the simulation made it.
#[derive(Clone, Debug)]
pub struct CaptureRecord {
    /// Timestamp (middle of the exposure).
    pub timestamp: Instant,
    /// Whether the LED was lit.
    pub led_lit: bool,
    /// Where the lens was (`None`: moving).
    pub focus: Option<FocusTarget>,
    /// The true pose at the timestamp.
    pub pose: Pose,
    /// The true mirror normal in the camera frame at the timestamp.
    pub mirror_normal_camera: Vec3,
    /// The frame (when [`SimInstrument::keep_frames`] is on).
    pub frame: Option<Frame>,
}

struct World {
    setup: SimSetup,
    trajectory: Box<dyn Trajectory>,
    clock: SimClock,
    led_lit: bool,
    lens: Lens,
    exposure_us: u32,
    captures: Vec<CaptureRecord>,
    keep_frames: bool,
}

impl World {
    fn lens_now(&mut self) -> Lens {
        if let Lens::Moving { to, done } = self.lens
            && self.clock.instant() >= done
        {
            self.lens = Lens::At(to);
        }
        self.lens
    }
}

/// The simulated instrument: hands out a sensor, an LED and a focus actuator that share one
/// world (and a [`SimClock`], which is also the delay).
#[derive(Clone)]
pub struct SimInstrument(Rc<RefCell<World>>);

impl std::fmt::Debug for SimInstrument {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let w = self.0.borrow();
        f.debug_struct("SimInstrument")
            .field("led_lit", &w.led_lit)
            .field("lens", &w.lens)
            .field("captures", &w.captures.len())
            .finish()
    }
}

impl SimInstrument {
    /// A simulation of `setup` with the artefact moving along `trajectory`; the lens starts at
    /// infinity, the LED dark. `None` when the two scenes differ in size.
    pub fn new(setup: SimSetup, trajectory: impl Trajectory + 'static, clock: SimClock) -> Option<Self> {
        if setup.board.camera.width != setup.spot.camera.width || setup.board.camera.height != setup.spot.camera.height
        {
            return None;
        }
        Some(SimInstrument(Rc::new(RefCell::new(World {
            setup,
            trajectory: Box::new(trajectory),
            clock,
            led_lit: false,
            lens: Lens::At(FocusTarget::Infinity),
            exposure_us: 1000,
            captures: Vec::new(),
            keep_frames: false,
        }))))
    }

    /// The sensor.
    pub fn sensor(&self) -> SimSensor {
        SimSensor(self.0.clone())
    }

    /// The LED.
    pub fn led(&self) -> SimLed {
        SimLed(self.0.clone())
    }

    /// The focus actuator.
    pub fn focus(&self) -> SimFocus {
        SimFocus(self.0.clone())
    }

    /// The clock.
    pub fn clock(&self) -> SimClock {
        self.0.borrow().clock.clone()
    }

    /// Whether the LED is lit now.
    pub fn led_lit(&self) -> bool {
        self.0.borrow().led_lit
    }

    /// Keep every rendered frame in the capture records (for replaying them).
    pub fn keep_frames(&self, on: bool) {
        self.0.borrow_mut().keep_frames = on;
    }

    /// The captures so far.
    pub fn captures(&self) -> Vec<CaptureRecord> {
        self.0.borrow().captures.clone()
    }

    /// The true pose at `t`.
    pub fn pose_at(&self, t: Instant) -> Pose {
        self.0.borrow().trajectory.pose_at(t)
    }

    /// Change the setup (between runs).
    pub fn with_setup(&self, f: impl FnOnce(&mut SimSetup)) {
        f(&mut self.0.borrow_mut().setup);
    }
}

/// The simulated sensor (`u16` pixels at the scenes' bit depth).
pub struct SimSensor(Rc<RefCell<World>>);

/// The simulated LED.
pub struct SimLed(Rc<RefCell<World>>);

/// The simulated focus actuator.
pub struct SimFocus(Rc<RefCell<World>>);

impl sensor::ErrorType for SimSensor {
    type Error = ErrorKind;
}

impl ImageSensor for SimSensor {
    type Pixel = u16;

    fn set_format(&mut self, format: FrameFormat) -> Result<(), ErrorKind> {
        if format == self.format() {
            Ok(())
        } else {
            Err(ErrorKind::Unsupported)
        }
    }

    fn format(&self) -> FrameFormat {
        let w = self.0.borrow();
        let c = &w.setup.board.camera;
        FrameFormat::packed(c.width, c.height, w.setup.board.sensor.bits)
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), ErrorKind> {
        if exposure_us == 0 {
            return Err(ErrorKind::Unsupported);
        }
        self.0.borrow_mut().exposure_us = exposure_us;
        Ok(())
    }

    fn capture(&mut self, buf: &mut [u16], timeout_us: u64) -> Result<FrameInfo, ErrorKind> {
        let format = self.format();
        let mut w = self.0.borrow_mut();
        let exp = w.exposure_us as u64;
        if exp + w.setup.readout_us > timeout_us {
            w.clock.advance_us(timeout_us);
            return Err(ErrorKind::Timeout);
        }
        if buf.len() < format.buffer_len() {
            return Err(ErrorKind::BufferTooSmall);
        }
        let lens = w.lens_now();
        let led = w.led_lit;
        let start = w.clock.instant();
        let stamp = start.add_micros(exp / 2);
        let pose = w.trajectory.pose_at(stamp);
        let n_c = pose.r * w.setup.mirror_normal_artefact;
        let k = w.captures.len() as u64;
        let s = &w.setup;
        let frame = match lens {
            Lens::At(FocusTarget::Working) => {
                let mut scene = s.board.clone();
                let rv = log_so3(&pose.r);
                scene.pose = PoseSpec {
                    rotation_vector_rad: [rv.x, rv.y, rv.z],
                    translation_mm: [pose.t_mm.x, pose.t_mm.y, pose.t_mm.z],
                };
                scene.exposure_e = s.board_e_per_us * exp as f64;
                scene.seed = s.seed.wrapping_add(k);
                crate::render_board(&scene)
            }
            _ => {
                let mut scene = s.spot.clone();
                scene.mirror_normal_camera = [n_c.x, n_c.y, n_c.z];
                let lit = led && lens == Lens::At(FocusTarget::Infinity);
                let scale = if lit {
                    s.spot_e_per_us * exp as f64 / s.spot.spot_e.max(1e-300)
                } else {
                    0.0
                };
                scene.spot_e = if lit { s.spot_e_per_us * exp as f64 } else { 0.0 };
                for g in &mut scene.extra_spots {
                    g.spot_e *= scale;
                }
                scene.seed = s.seed.wrapping_add(k);
                crate::render_spot(&scene)
            }
        }
        .map_err(|_| ErrorKind::Other)?;
        buf[..frame.data.len()].copy_from_slice(&frame.data);
        let keep = w.keep_frames;
        w.captures.push(CaptureRecord {
            timestamp: stamp,
            led_lit: led,
            focus: match lens {
                Lens::At(t) => Some(t),
                Lens::Moving { .. } => None,
            },
            pose,
            mirror_normal_camera: n_c,
            frame: keep.then_some(frame),
        });
        let readout = w.setup.readout_us;
        w.clock.advance_us(exp + readout);
        Ok(FrameInfo {
            timestamp: stamp,
            format,
            sequence: k as u32,
        })
    }
}

impl digital::ErrorType for SimLed {
    type Error = Infallible;
}

impl OutputPin for SimLed {
    fn set_low(&mut self) -> Result<(), Infallible> {
        self.0.borrow_mut().led_lit = false;
        Ok(())
    }

    fn set_high(&mut self) -> Result<(), Infallible> {
        self.0.borrow_mut().led_lit = true;
        Ok(())
    }
}

impl focus::ErrorType for SimFocus {
    type Error = Infallible;
}

impl FocusActuator for SimFocus {
    fn move_to(&mut self, target: FocusTarget) -> Result<(), Infallible> {
        let mut w = self.0.borrow_mut();
        // Commanding the position the lens is at takes no time.
        if w.lens_now() != Lens::At(target) {
            let done = w.clock.instant().add_micros(w.setup.focus_move_us);
            w.lens = Lens::Moving { to: target, done };
        }
        Ok(())
    }

    fn is_settled(&mut self) -> Result<bool, Infallible> {
        Ok(matches!(self.0.borrow_mut().lens_now(), Lens::At(_)))
    }
}
