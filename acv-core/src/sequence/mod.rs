//! The measurement sequence of the instrument (the paper's section 2.4) as a Sans-IO state
//! machine.
//!
//! One measurement is an **autocollimation frame** (LED on, focus at infinity: the returned spot
//! gives the mirror's two tilts) followed by a **photogrammetry frame** (LED off, focus at the
//! working distance: the chessboard corners), fused by the space resection in the configured
//! [`Mode`]. In **continuous** mode the two frames alternate, `AC PG AC PG AC …`, and every
//! photogrammetry frame is fused with the tilt linearly interpolated in time between the two
//! autocollimation frames that bracket it, so that a moving artefact is measured at one instant.
//!
//! The machine does no I/O, reads no clock and never allocates (the style of `quinn-proto` and
//! the unbuffered `rustls` API). The caller owns the hardware and time:
//!
//! 1. [`Sequence::poll_action`] hands out the next [`Action`] (switch the LED, move the focus,
//!    capture a frame, wait until an instant). At most one action is outstanding at a time.
//! 2. The caller performs it and reports back with exactly one of the `handle_*` methods named
//!    in the action's documentation, passing the current monotonic time ([`Instant`]).
//!    Deadlines are the machine's: [`Sequence::poll_timeout`] says when to call
//!    [`Sequence::handle_timeout`] if nothing else happened first.
//! 3. After every `handle_*` call (and after [`Sequence::stop`]) the caller drains
//!    [`Sequence::poll_event`]: [`Event::Measurement`]s and finally one [`Event::Finished`].
//!
//! Guarantees: every capture has a deadline (exposure plus `capture_timeout`) and every
//! focus move a settle deadline (`settle_timeout`); a frame that arrives late, or whose
//! timestamp says its exposure started before the capture was requested, is refused. **Every ending, failed or
//! not, is preceded by an `Led { on: false }` action**, and [`Event::Finished`] is only reported
//! once the caller has acknowledged it (if switching the LED off itself fails the ending still
//! comes, as [`SequenceError::LedFault`] unless an earlier failure is being reported).
//!
//! Storage is the caller's ([`Buffers`], smoltcp style): the chessboard detector's scratch, the
//! corner buffer and the pixel buffer; [`CornerStore`] holds the two small ones with their
//! capacity as a const generic. The artefact's calibrated points are borrowed too
//! ([`Artefact::points_mm`], in the detector's row-major `(j, i)` order).
//!
//! A typical blocking loop (the `Instrument` driver of `acv-hal` is this loop over hardware
//! traits):
//!
//! ```text
//! loop {
//!     while let Some(ev) = seq.poll_event() { … Event::Finished(_) => return … }
//!     match seq.poll_action() {
//!         Some(Action::Led { on }) => seq.handle_led(now(), set_led(on)),
//!         Some(Action::Focus { target, settle_by }) => { move; poll is_settled until settle_by;
//!             seq.handle_focus_settled(now()) or seq.handle_timeout(now()) }
//!         Some(Action::Capture { exposure, deadline, .. }) => match capture() {
//!             Ok((stamp, view)) => seq.handle_frame(now(), stamp, &view),
//!             Err(e) => seq.handle_capture_error(now(), e) },
//!         Some(Action::WaitUntil(t)) => { sleep_until(t); seq.handle_timeout(now()) }
//!         None => sleep_until(seq.poll_timeout()) then seq.handle_timeout(now()),
//!     }
//! }
//! ```

use crate::autocollimation::{AutocollimationError, Autocollimator};
use crate::camera::Intrinsics;
use crate::chessboard::{self, Board, ChessboardError, Corner, Detection};
use crate::consistency::{Chi2Test, TiltAgreement, image_scale, tilt_agreement};
use crate::fusion::{self, TiltReading};
use crate::image::{ImageView, Pixel};
use crate::math::{Vec3, all_finite, norm3};
use crate::pose::Pose;
use crate::resection::{
    CornerStatus, Correspondences, Estimator, Mode, ResectError, ResectOptions, Resection, RobustOptions,
    RobustStorage, Screening, Start, resect, resect_robust,
};
use crate::spot::{Spot, SpotConfig, SpotError, estimate_background, find_spot, find_spot_with_background};
use crate::tracking::{SearchPath, SearchPaths, Tracker, TrackingConfig};
use crate::uncertainty::PoseCovariance;

mod offline;

pub use crate::fusion::Tilts;
pub use crate::time::{Duration, Instant};
pub use offline::{OfflineError, measure_frames};

/// The two optical channels of the instrument (one camera, two focus and LED states).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Channel {
    /// LED on, focus at infinity: the returned spot.
    Autocollimation,
    /// LED off, focus at the working distance: the artefact's reference points.
    Photogrammetry,
}

impl Channel {
    /// The LED state this channel needs.
    pub const fn led_on(self) -> bool {
        matches!(self, Channel::Autocollimation)
    }

    /// The focus this channel needs.
    pub const fn focus(self) -> FocusTarget {
        match self {
            Channel::Autocollimation => FocusTarget::Infinity,
            Channel::Photogrammetry => FocusTarget::Working,
        }
    }
}

/// Where the focus actuator must go. The positions themselves (steps, dioptres) belong to the
/// actuator's calibration, not to the sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FocusTarget {
    /// Focus at infinity: the autocollimation channel.
    Infinity,
    /// Focus on the artefact at its working distance: the photogrammetry channel.
    Working,
}

/// The next thing the caller must do. Each variant names the `handle_*` call that completes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Action {
    /// Switch the LED. Complete with [`Sequence::handle_led`] (`Ok` once the output is set,
    /// `Err` if the driver reports a fault).
    Led {
        /// True: on.
        on: bool,
    },
    /// Start moving the focus to `target`, then wait until it has settled. Complete with
    /// [`Sequence::handle_focus_settled`] once the actuator reports settled, with
    /// [`Sequence::handle_focus_error`] if it reports a fault, or with
    /// [`Sequence::handle_timeout`] once `settle_by` has passed.
    Focus {
        /// The position.
        target: FocusTarget,
        /// The focus must have settled by then.
        settle_by: Instant,
    },
    /// Capture one frame of `channel` with the given exposure. Complete with
    /// [`Sequence::handle_frame`] (the frame and its exposure timestamp), with
    /// [`Sequence::handle_capture_error`] if the sensor reports a failure, or with
    /// [`Sequence::handle_timeout`] once `deadline` has passed.
    Capture {
        /// Which channel the frame is for (LED and focus are already set).
        channel: Channel,
        /// Exposure time (at most `u32::MAX` µs, checked by [`Sequence::new`], so that a
        /// sensor taking `u32` microseconds can be given it).
        exposure: Duration,
        /// The frame must have been handed over by then.
        deadline: Instant,
    },
    /// Do nothing until the instant (LED settling, frame pacing). Complete with
    /// [`Sequence::handle_timeout`] at or after it.
    WaitUntil(Instant),
}

/// Why a capture failed, as the caller's sensor reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum CaptureFailure {
    /// The sensor gave up waiting for the frame.
    Timeout,
    /// The frame was lost (buffer overrun, transfer error); another capture may succeed.
    Dropped,
    /// The sensor or its driver failed.
    Fault,
}

impl core::fmt::Display for CaptureFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            CaptureFailure::Timeout => "the sensor gave up waiting for the frame",
            CaptureFailure::Dropped => "the frame was lost",
            CaptureFailure::Fault => "the sensor or its driver failed",
        })
    }
}

impl core::error::Error for CaptureFailure {}

/// Single measurement or continuous alternation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum RunMode {
    /// One autocollimation frame, one photogrammetry frame, one [`Measurement`], then the end.
    Single,
    /// `AC PG AC PG …` until [`Sequence::stop`] or a failure; every photogrammetry frame gives a
    /// measurement with the tilt interpolated to its timestamp from the two bracketing
    /// autocollimation frames.
    Continuous,
}

/// The artefact: the board to detect, its calibrated points and mirror normal.
#[derive(Clone, Copy, Debug)]
pub struct Artefact<'a> {
    /// The chessboard (inner corners).
    pub board: Board,
    /// Calibrated artefact-frame coordinates of the corners, mm, in the detector's row-major
    /// `(j, i)` order (`board.corners()` of them). For an ideal board, [`board_points_mm`].
    pub points_mm: &'a [[f64; 3]],
    /// Calibrated unit mirror normal in the artefact frame (out of the mirror, towards the
    /// camera; `(0, 0, -1)` for a mirror parallel to the board).
    pub normal_artefact: Vec3,
}

/// Fill `out` with the ideal corner coordinates of `board` with squares of `square_mm`, in the
/// detector's order (the pinned board frame of [`crate::conventions`]). Returns the number
/// written, or `None` when `out` is shorter than `board.corners()`.
pub fn board_points_mm(board: Board, square_mm: f64, out: &mut [[f64; 3]]) -> Option<usize> {
    let n = board.corners();
    if out.len() < n {
        return None;
    }
    for j in 0..board.rows {
        for i in 0..board.cols {
            out[j * board.cols + i] = board.corner_mm(i, j, square_mm);
        }
    }
    Some(n)
}

/// Everything the sequence needs to know about the instrument and the run.
#[derive(Clone, Copy, Debug)]
pub struct SequenceConfig {
    /// Estimator of the fusion: [`Mode::FourDof`] (the paper's), [`Mode::SixDof`] (tilts
    /// measured and reported but not used) or [`Mode::Soft`].
    pub mode: Mode,
    /// Single measurement or continuous.
    pub run: RunMode,
    /// The photogrammetry (working-focus) camera.
    pub camera: Intrinsics,
    /// The autocollimation channel.
    pub autocollimator: Autocollimator,
    /// Standard uncertainty of each tilt from the channel's characterisation, rad (combined in
    /// quadrature with the spot's statistical uncertainty for the constraint).
    pub sigma_tilt_rad: f64,
    /// Corner noise, px; `None`: the RMS of the detector's per-corner uncertainties.
    pub sigma_px: Option<f64>,
    /// The resection's screening of outlying corners ([`crate::resection::robust`]): a corner
    /// the detector flagged enters with its own raised sigma, a clean one with `sigma_px`.
    pub robust: RobustOptions,
    /// Spot finder settings.
    pub spot: SpotConfig,
    /// Exposure of the autocollimation frame (non-zero, at most `u32::MAX` µs).
    pub exposure_ac: Duration,
    /// Exposure of the photogrammetry frame (non-zero, at most `u32::MAX` µs).
    pub exposure_pg: Duration,
    /// Time allowed for a frame beyond its exposure (readout, transfer; non-zero).
    pub capture_timeout: Duration,
    /// Time allowed for a focus move to settle (non-zero).
    pub settle_timeout: Duration,
    /// Wait after switching the LED before the next step (rise and decay; zero: none).
    pub led_settle: Duration,
    /// Dropped frames tolerated per capture before the sequence fails.
    pub max_dropped_frames: u8,
    /// Continuous mode: least time between the starts of two autocollimation frames (zero: as
    /// fast as the hardware goes).
    pub period: Duration,
    /// Continuous mode: the bracketing autocollimation frames may be at most this far apart
    /// (linear interpolation over a longer gap is not trusted).
    pub max_interpolation_gap: Duration,
    /// Continuous mode: search the next frames only where the board and the spot are predicted
    /// ([`crate::tracking`]), the whole frame when that fails and periodically.
    pub tracking: TrackingConfig,
}

impl SequenceConfig {
    /// A configuration with the instrument's usual timing: 4-DOF, single measurement, the
    /// spot finder's defaults, 1 ms / 5 ms exposures, 100 ms capture and 200 ms settle
    /// timeouts, 1 ms LED settling, 2 dropped frames tolerated, 200 ms interpolation gap,
    /// tracking on ([`TrackingConfig::default`]).
    pub fn new(camera: Intrinsics, autocollimator: Autocollimator, sigma_tilt_rad: f64) -> Self {
        SequenceConfig {
            mode: Mode::FourDof,
            run: RunMode::Single,
            camera,
            autocollimator,
            sigma_tilt_rad,
            sigma_px: None,
            robust: RobustOptions::default(),
            spot: SpotConfig::default(),
            exposure_ac: Duration::from_millis(1),
            exposure_pg: Duration::from_millis(5),
            capture_timeout: Duration::from_millis(100),
            settle_timeout: Duration::from_millis(200),
            led_settle: Duration::from_millis(1),
            max_dropped_frames: 2,
            period: Duration::ZERO,
            max_interpolation_gap: Duration::from_millis(200),
            tracking: TrackingConfig::default(),
        }
    }
}

/// Why a configuration or the storage was refused by [`Sequence::new`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConfigError {
    /// The camera intrinsics are not finite or a focal length is not positive.
    Camera,
    /// The autocollimator is invalid.
    Autocollimator(AutocollimationError),
    /// The spot finder configuration is invalid.
    Spot,
    /// The board has fewer than 2 or more than [`chessboard::MAX_SIDE`] corners per side.
    Board,
    /// `points_mm` does not hold exactly one point per corner, or a point is not finite.
    Points {
        /// Corners of the board.
        expected: usize,
        /// Points given.
        got: usize,
    },
    /// The mirror normal is zero or not finite.
    MirrorNormal,
    /// `sigma_tilt_rad` or `sigma_px` is negative, zero (`sigma_px`) or not finite.
    Sigma,
    /// A timeout or an exposure is zero, or an exposure exceeds `u32::MAX` µs.
    Timing,
    /// A tracking setting is out of range ([`TrackingConfig::is_valid`]).
    Tracking,
    /// The corner or pixel buffer holds fewer than `board.corners()` entries.
    BufferTooSmall {
        /// Entries needed.
        needed: usize,
    },
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use ConfigError::*;
        match self {
            Camera => write!(f, "camera intrinsics must be finite with positive focal lengths"),
            Autocollimator(e) => write!(f, "invalid autocollimator: {e:?}"),
            Spot => write!(f, "invalid spot-finder configuration"),
            Board => write!(
                f,
                "board size must be 2..={} inner corners per side",
                chessboard::MAX_SIDE
            ),
            Points { expected, got } => {
                write!(
                    f,
                    "{got} artefact points for {expected} corners, or a point is not finite"
                )
            }
            MirrorNormal => write!(f, "the artefact's mirror normal must be finite and non-zero"),
            Sigma => write!(f, "sigma_tilt_rad must be >= 0 and sigma_px > 0, both finite"),
            Timing => write!(f, "exposures and timeouts must be non-zero"),
            Tracking => write!(
                f,
                "tracking: full_frame_every must be >= 1, the margins finite and >= 0, max_area_fraction in (0, 1]"
            ),
            BufferTooSmall { needed } => write!(f, "corner and pixel buffers must hold {needed} entries"),
        }
    }
}

impl core::error::Error for ConfigError {}

/// Why a sequence ended without (further) measurements. Every one of them is reported only
/// after the LED has been commanded off.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SequenceError {
    /// No spot in the autocollimation frame (mirror out of range or not in the beam, or the LED
    /// is not lit).
    NoSpot,
    /// Continuous mode: the spot of earlier frames is gone.
    SpotLost,
    /// Several comparable spots (ghosts, a second mirror).
    SeveralSpots {
        /// Comparable regions.
        count: u32,
    },
    /// The spot is saturated (exposure too long for the return).
    SpotSaturated {
        /// Saturated pixels.
        pixels: u32,
    },
    /// The spot finder failed otherwise (touches the border, too large, fit failed).
    Spot(SpotError),
    /// The spot position does not correspond to a mirror normal.
    Autocollimation(AutocollimationError),
    /// No chessboard in the photogrammetry frame.
    BoardNotFound,
    /// The board was found but its labelling is not unique (symmetric board): the roll would be
    /// ambiguous.
    BoardAmbiguous,
    /// Only part of the board is visible.
    BoardPartiallyVisible {
        /// Corners found.
        found: usize,
        /// Corners of the board.
        expected: usize,
    },
    /// The detector failed otherwise (wrong size, refinement failed, frame too small).
    Board(ChessboardError),
    /// The space resection failed.
    Resection(ResectError),
    /// The focus did not report settled by its deadline.
    FocusNotSettled {
        /// Where it was going.
        target: FocusTarget,
    },
    /// The focus actuator reported a fault.
    FocusFault {
        /// Where it was going.
        target: FocusTarget,
    },
    /// No frame by the capture deadline.
    FrameTimeout {
        /// The channel.
        channel: Channel,
    },
    /// More than `max_dropped_frames` consecutive frames were lost.
    FrameDropped {
        /// The channel.
        channel: Channel,
    },
    /// The sensor reported a fault.
    CaptureFault {
        /// The channel.
        channel: Channel,
    },
    /// The frame's exposure started before the capture was requested (a stale buffered frame,
    /// taken with the wrong LED or focus state).
    StaleFrame {
        /// The channel.
        channel: Channel,
    },
    /// The LED driver reported a fault.
    LedFault {
        /// The state that was commanded.
        on: bool,
    },
    /// Continuous mode: the photogrammetry timestamp is not between the bracketing
    /// autocollimation timestamps, or these are more than `max_interpolation_gap` apart.
    Interpolation,
    /// The chessboard scratch buffer is too small for the frame.
    ScratchTooSmall {
        /// `f32`s needed.
        needed: usize,
    },
    /// The sequence was stopped before it produced a measurement.
    Stopped,
}

impl core::fmt::Display for SequenceError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use SequenceError::*;
        match self {
            NoSpot => write!(
                f,
                "no autocollimation spot (mirror out of range, or the LED is not lit)"
            ),
            SpotLost => write!(f, "the autocollimation spot was lost"),
            SeveralSpots { count } => write!(f, "{count} comparable autocollimation spots"),
            SpotSaturated { pixels } => write!(f, "the autocollimation spot is saturated ({pixels} px)"),
            Spot(e) => write!(f, "spot: {e}"),
            Autocollimation(e) => write!(f, "autocollimation: {e:?}"),
            BoardNotFound => write!(f, "no chessboard in the photogrammetry frame"),
            BoardAmbiguous => write!(f, "the chessboard labelling is ambiguous (symmetric board)"),
            BoardPartiallyVisible { found, expected } => {
                write!(f, "chessboard only partly visible: {found} of {expected} corners")
            }
            Board(e) => write!(f, "chessboard: {e}"),
            Resection(e) => write!(f, "resection: {e}"),
            FocusNotSettled { target } => write!(f, "focus ({target:?}) did not settle in time"),
            FocusFault { target } => write!(f, "focus actuator fault while moving to {target:?}"),
            FrameTimeout { channel } => write!(f, "{channel:?} frame timed out"),
            FrameDropped { channel } => write!(f, "{channel:?} frames dropped"),
            CaptureFault { channel } => write!(f, "image sensor fault ({channel:?} frame)"),
            StaleFrame { channel } => write!(f, "stale {channel:?} frame (exposed before it was requested)"),
            LedFault { on } => write!(f, "LED fault (switching {})", if *on { "on" } else { "off" }),
            Interpolation => write!(
                f,
                "tilt interpolation impossible (timestamps out of order or too far apart)"
            ),
            ScratchTooSmall { needed } => write!(f, "chessboard scratch too small: {needed} f32 needed"),
            Stopped => write!(f, "stopped before a measurement"),
        }
    }
}

impl core::error::Error for SequenceError {}

/// The part of the instrument a [`SequenceError`] comes from (in the spirit of
/// embedded-hal's `ErrorKind`): what a caller branches on (retry the capture, re-aim the
/// mirror, check the hardware) without matching every variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ErrorKind {
    /// The autocollimation frame: no, lost, several or saturated spot, the spot finder, or a
    /// spot that is no mirror normal.
    Autocollimation,
    /// The photogrammetry frame: no, ambiguous or partial board, the detector, its scratch.
    Photogrammetry,
    /// The fusion of the two: the tilt interpolation or the space resection.
    Fusion,
    /// The hardware: LED, focus or sensor fault, timeout, dropped or stale frame.
    Hardware,
    /// The caller stopped the sequence.
    Stopped,
}

impl SequenceError {
    /// Which part of the instrument failed.
    pub const fn kind(&self) -> ErrorKind {
        use SequenceError::*;
        match self {
            NoSpot | SpotLost | SeveralSpots { .. } | SpotSaturated { .. } | Spot(_) | Autocollimation(_) => {
                ErrorKind::Autocollimation
            }
            BoardNotFound | BoardAmbiguous | BoardPartiallyVisible { .. } | Board(_) | ScratchTooSmall { .. } => {
                ErrorKind::Photogrammetry
            }
            Resection(_) | Interpolation => ErrorKind::Fusion,
            FocusNotSettled { .. }
            | FocusFault { .. }
            | FrameTimeout { .. }
            | FrameDropped { .. }
            | CaptureFault { .. }
            | StaleFrame { .. }
            | LedFault { .. } => ErrorKind::Hardware,
            Stopped => ErrorKind::Stopped,
        }
    }
}

/// A `handle_*` call that does not answer the outstanding action (API misuse; the machine's
/// state is unchanged).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UnexpectedInput;

impl core::fmt::Display for UnexpectedInput {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("the answer does not match the outstanding action")
    }
}

impl core::error::Error for UnexpectedInput {}

/// The LED driver reported that it could not switch the LED (answer to [`Action::Led`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LedFailure;

impl core::fmt::Display for LedFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("the LED driver could not switch the LED")
    }
}

impl core::error::Error for LedFailure {}

/// One 6-DOF measurement.
#[derive(Clone, Copy, Debug)]
pub struct Measurement {
    /// Running number within the sequence (0 for the first).
    pub index: u32,
    /// The resection: pose, its covariance in frames A and B, RMS, χ², iterations.
    pub resection: Resection,
    /// The tilts fed to (or, in 6-DOF mode, reported beside) the resection.
    pub tilts: Tilts,
    /// The autocollimation spot of the latest autocollimation frame (quality: SNR, width,
    /// reduced χ²).
    pub spot: Spot,
    /// The chessboard detection (corner count, RMS corner uncertainty, square size).
    pub board: Detection,
    /// Corner noise used by the resection, px.
    pub sigma_px: f64,
    /// What the resection's screening of outlying corners did (the per-corner outcome is in
    /// the caller's [`Buffers::status`], see [`Sequence::corner_status`]).
    pub screening: Screening,
    /// The fit's χ² against its degrees of freedom with the declared noise.
    pub fit_test: Chi2Test,
    /// The image's own tilt (a 6-DOF fit on the same corners, which does not use the
    /// autocollimator) against the measured tilt; `None` when that fit failed (too few corners
    /// for 6 DOF, degenerate geometry).
    pub agreement: Option<TiltAgreement>,
    /// Timestamps of the autocollimation frame(s): equal in single mode, the bracketing pair in
    /// continuous mode.
    pub ac_times: [Instant; 2],
    /// Timestamp of the photogrammetry frame: the instant of the pose.
    pub pg_time: Instant,
    /// How the spot and the board were searched: whole frame, tracked region, or reacquired
    /// in the whole frame after the region failed ([`crate::tracking`]).
    pub search: SearchPaths,
}

impl Measurement {
    /// The estimator used.
    pub fn mode(&self) -> Mode {
        self.resection.mode
    }

    /// The pose (artefact → camera).
    pub fn pose(&self) -> &Pose {
        &self.resection.pose
    }

    /// The pose covariance in both reporting frames.
    pub fn covariance(&self) -> &PoseCovariance {
        &self.resection.covariance
    }
}

/// How a sequence ended.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Ending {
    /// Single mode: the measurement was reported.
    Completed,
    /// [`Sequence::stop`] was called.
    Stopped,
    /// A failure.
    Failed(SequenceError),
}

/// What [`Sequence::poll_event`] reports.
#[derive(Clone, Copy, Debug)]
#[allow(clippy::large_enum_variant)] // returned by value once per measurement, never stored in bulk
pub enum Event {
    /// A measurement.
    Measurement(Measurement),
    /// The sequence is over (the LED has been commanded off); nothing follows.
    Finished(Ending),
}

/// The caller's storage for one sequence.
#[derive(Debug)]
pub struct Buffers<'s> {
    /// The chessboard detector's scratch, at least [`chessboard::scratch_len`] of the frame.
    pub scratch: &'s mut [f32],
    /// Detected corners, at least `board.corners()`.
    pub corners: &'s mut [Corner],
    /// Corner pixels for the resection, at least `board.corners()`.
    pub pixels: &'s mut [[f64; 2]],
    /// The resection's per-corner weights, at least `board.corners()`.
    pub weights: &'s mut [f64],
    /// The per-corner outcome of the resection's screening (residual, weight, rejection), at
    /// least `board.corners()`; row-major `(j, i)` like the corners.
    pub status: &'s mut [CornerStatus],
}

/// Corner, pixel and screening buffers for up to `N` corners (a 9×6 board needs 54).
#[derive(Clone, Debug)]
pub struct CornerStore<const N: usize> {
    corners: [Corner; N],
    pixels: [[f64; 2]; N],
    weights: [f64; N],
    status: [CornerStatus; N],
}

impl<const N: usize> Default for CornerStore<N> {
    fn default() -> Self {
        CornerStore {
            corners: [Corner::default(); N],
            pixels: [[0.0; 2]; N],
            weights: [0.0; N],
            status: [CornerStatus::default(); N],
        }
    }
}

impl<const N: usize> CornerStore<N> {
    /// [`Buffers`] from these and a scratch buffer.
    pub fn buffers<'s>(&'s mut self, scratch: &'s mut [f32]) -> Buffers<'s> {
        Buffers {
            scratch,
            corners: &mut self.corners,
            pixels: &mut self.pixels,
            weights: &mut self.weights,
            status: &mut self.status,
        }
    }

    /// The corners of the latest detection (the first `board.corners()` are valid after a
    /// measurement), for reports once the sequence is done.
    pub fn corners(&self) -> &[Corner] {
        &self.corners
    }

    /// The screening's per-corner outcome of the latest measurement (first `board.corners()`).
    pub fn status(&self) -> &[CornerStatus] {
        &self.status
    }
}

/// One autocollimation reading (tilts, covariance, time) with its spot.
#[derive(Clone, Copy, Debug)]
struct AcSample {
    reading: TiltReading,
    spot: Spot,
    path: SearchPath,
}

/// A photogrammetry frame waiting for its second bracketing autocollimation frame.
#[derive(Clone, Copy, Debug)]
struct PgSample {
    time: Instant,
    detection: Detection,
    sigma_px: f64,
    path: SearchPath,
}

/// What the machine waits for.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Wait {
    /// Nothing outstanding (an action is pending or the machine is finished).
    Nothing,
    /// The acknowledgement of an LED switch for `channel`'s frame (`None`: the final one).
    Led { on: bool, next: Option<Channel> },
    /// LED settling before `channel`'s focus move.
    LedSettle { until: Instant, channel: Channel },
    /// Frame pacing before `channel`'s LED switch.
    Pace { until: Instant, channel: Channel },
    /// The focus for `channel`.
    Focus { channel: Channel, deadline: Instant },
    /// A frame.
    Frame {
        channel: Channel,
        deadline: Instant,
        /// The earliest valid timestamp: the request plus half the exposure.
        earliest: Instant,
        dropped: u8,
    },
}

/// Where the machine is in its life: every ending goes `Running → Ending → Finished`, the LED-off
/// acknowledgement being the step from `Ending` to `Finished`.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Measuring.
    Running,
    /// The ending is decided; it is reported once the final LED-off is acknowledged.
    Ending(Ending),
    /// [`Event::Finished`] has been produced; nothing follows.
    Finished,
}

/// The measurement sequence. See the [module documentation](self) for the protocol.
#[derive(Debug)]
pub struct Sequence<'s> {
    cfg: SequenceConfig,
    artefact: Artefact<'s>,
    buf: Buffers<'s>,
    pending_action: Option<Action>,
    wait: Wait,
    /// Running, ending (the final LED-off outstanding) or finished.
    phase: Phase,
    measurement: Option<Measurement>,
    /// Single mode: the measurement, reported after the final LED-off.
    held: Option<Measurement>,
    end_event: Option<Ending>,
    ac_prev: Option<AcSample>,
    pg_pending: Option<PgSample>,
    seen_spot: bool,
    cycle_start: Option<Instant>,
    count: u32,
    tracker: Tracker,
}

impl<'s> Sequence<'s> {
    /// A sequence ready to start: the first [`poll_action`](Self::poll_action) switches the LED
    /// on for the first autocollimation frame. Validates the configuration and the storage.
    pub fn new(cfg: SequenceConfig, artefact: Artefact<'s>, buf: Buffers<'s>) -> Result<Self, ConfigError> {
        cfg.camera.validate().map_err(|_| ConfigError::Camera)?;
        cfg.autocollimator.validate().map_err(ConfigError::Autocollimator)?;
        cfg.spot.validate().map_err(|_| ConfigError::Spot)?;
        let b = artefact.board;
        if b.cols < 2 || b.rows < 2 || b.cols > chessboard::MAX_SIDE || b.rows > chessboard::MAX_SIDE {
            return Err(ConfigError::Board);
        }
        let n = b.corners();
        if artefact.points_mm.len() != n || !artefact.points_mm.iter().all(|p| all_finite(p)) {
            return Err(ConfigError::Points {
                expected: n,
                got: artefact.points_mm.len(),
            });
        }
        let nn = norm3(&artefact.normal_artefact);
        if !(nn.is_finite() && nn > 0.0) {
            return Err(ConfigError::MirrorNormal);
        }
        if !(cfg.sigma_tilt_rad.is_finite() && cfg.sigma_tilt_rad >= 0.0)
            || cfg.sigma_px.is_some_and(|s| !(s.is_finite() && s > 0.0))
        {
            return Err(ConfigError::Sigma);
        }
        let max_exposure = Duration::from_micros(u32::MAX as u64);
        if cfg.exposure_ac.is_zero()
            || cfg.exposure_pg.is_zero()
            || cfg.capture_timeout.is_zero()
            || cfg.settle_timeout.is_zero()
            || cfg.exposure_ac > max_exposure
            || cfg.exposure_pg > max_exposure
        {
            return Err(ConfigError::Timing);
        }
        if !cfg.tracking.is_valid() {
            return Err(ConfigError::Tracking);
        }
        if buf.corners.len() < n || buf.pixels.len() < n || buf.weights.len() < n || buf.status.len() < n {
            return Err(ConfigError::BufferTooSmall { needed: n });
        }
        Ok(Sequence {
            cfg,
            artefact,
            buf,
            pending_action: Some(Action::Led { on: true }),
            wait: Wait::Led {
                on: true,
                next: Some(Channel::Autocollimation),
            },
            phase: Phase::Running,
            measurement: None,
            held: None,
            end_event: None,
            ac_prev: None,
            pg_pending: None,
            seen_spot: false,
            cycle_start: None,
            count: 0,
            tracker: Tracker::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SequenceConfig {
        &self.cfg
    }

    /// The screening's per-corner outcome of the latest measurement, in the corners' order
    /// (valid after an [`Event::Measurement`]).
    pub fn corner_status(&self) -> &[CornerStatus] {
        let n = self.artefact.board.corners().min(self.buf.status.len());
        &self.buf.status[..n]
    }

    /// The corners the latest measurement was fitted to, row-major `(j, i)` (valid after an
    /// [`Event::Measurement`], until the next photogrammetry frame is detected).
    pub fn corners(&self) -> &[Corner] {
        let n = self.artefact.board.corners().min(self.buf.corners.len());
        &self.buf.corners[..n]
    }

    /// The next action, or `None` while the machine waits for an answer (or has finished).
    /// Call it after construction and after every `handle_*` call until it returns `None`
    /// (it returns each action once; at most one is outstanding).
    pub fn poll_action(&mut self) -> Option<Action> {
        self.pending_action.take()
    }

    /// The instant at which [`handle_timeout`](Self::handle_timeout) must be called if no other
    /// answer came first: the outstanding capture's or focus move's deadline, or the end of a
    /// wait. `None` when nothing is timed. Call it after `poll_action` returns `None`.
    pub fn poll_timeout(&self) -> Option<Instant> {
        match self.wait {
            Wait::LedSettle { until, .. } | Wait::Pace { until, .. } => Some(until),
            Wait::Focus { deadline, .. } | Wait::Frame { deadline, .. } => Some(deadline),
            Wait::Nothing | Wait::Led { .. } => None,
        }
    }

    /// The next event: measurements, then one [`Event::Finished`]. Drain it after every
    /// `handle_*` call and after [`stop`](Self::stop).
    pub fn poll_event(&mut self) -> Option<Event> {
        if let Some(m) = self.measurement.take() {
            return Some(Event::Measurement(m));
        }
        self.end_event.take().map(Event::Finished)
    }

    /// True once [`Event::Finished`] has been produced.
    pub fn is_finished(&self) -> bool {
        matches!(self.phase, Phase::Finished)
    }

    /// End the sequence (continuous mode, or to abort): any outstanding action is abandoned, a
    /// frame handed in later is refused, and the LED is switched off before
    /// [`Ending::Stopped`] is reported. No effect once an ending is under way.
    pub fn stop(&mut self, _now: Instant) {
        if self.phase == Phase::Running {
            self.end(Ending::Stopped);
        }
    }

    /// Answer to [`Action::Led`]: `Ok(())` once the LED output is set, `Err(LedFailure)` if the
    /// driver reported a fault.
    pub fn handle_led(&mut self, now: Instant, result: Result<(), LedFailure>) -> Result<(), UnexpectedInput> {
        let (on, next) = self.answer(|w| match w {
            Wait::Led { on, next } => Some((on, next)),
            _ => None,
        })?;
        match (next, result) {
            (None, r) => {
                // The final LED-off: report the ending (an LED fault only if nothing worse).
                let mut ending = match self.phase {
                    Phase::Ending(e) => e,
                    Phase::Running | Phase::Finished => Ending::Stopped,
                };
                if r.is_err() && !matches!(ending, Ending::Failed(_)) {
                    ending = Ending::Failed(SequenceError::LedFault { on: false });
                }
                self.phase = Phase::Finished;
                // Single mode: the measurement held back until the LED is off.
                if let Some(m) = self.held.take() {
                    self.measurement = Some(m);
                }
                self.end_event = Some(ending);
            }
            (Some(_), Err(LedFailure)) => self.fail(SequenceError::LedFault { on }),
            (Some(channel), Ok(())) => {
                // A cycle starts when the LED is on for its autocollimation frame (the first
                // one's LED command is issued before the machine knows the time).
                if channel == Channel::Autocollimation {
                    self.cycle_start = Some(now);
                }
                if !self.cfg.led_settle.is_zero() {
                    let until = now + self.cfg.led_settle;
                    self.pending_action = Some(Action::WaitUntil(until));
                    self.wait = Wait::LedSettle { until, channel };
                } else {
                    self.start_focus(now, channel);
                }
            }
        }
        Ok(())
    }

    /// Answer to [`Action::Focus`]: the actuator reports settled. Late (after `settle_by`) counts
    /// as not settled.
    pub fn handle_focus_settled(&mut self, now: Instant) -> Result<(), UnexpectedInput> {
        let (channel, deadline) = self.answer(|w| match w {
            Wait::Focus { channel, deadline } => Some((channel, deadline)),
            _ => None,
        })?;
        if now > deadline {
            self.fail(SequenceError::FocusNotSettled {
                target: channel.focus(),
            });
        } else {
            self.start_capture(now, channel, 0);
        }
        Ok(())
    }

    /// Answer to [`Action::Focus`]: the actuator reported a fault.
    pub fn handle_focus_error(&mut self, _now: Instant) -> Result<(), UnexpectedInput> {
        let channel = self.answer(|w| match w {
            Wait::Focus { channel, .. } => Some(channel),
            _ => None,
        })?;
        self.fail(SequenceError::FocusFault {
            target: channel.focus(),
        });
        Ok(())
    }

    /// Answer to [`Action::Capture`]: the sensor failed. `Dropped` is retried (with a new
    /// deadline) up to `max_dropped_frames` times.
    pub fn handle_capture_error(&mut self, now: Instant, failure: CaptureFailure) -> Result<(), UnexpectedInput> {
        let (channel, dropped) = self.answer(|w| match w {
            Wait::Frame { channel, dropped, .. } => Some((channel, dropped)),
            _ => None,
        })?;
        match failure {
            CaptureFailure::Timeout => self.fail(SequenceError::FrameTimeout { channel }),
            CaptureFailure::Fault => self.fail(SequenceError::CaptureFault { channel }),
            CaptureFailure::Dropped if dropped < self.cfg.max_dropped_frames => {
                self.start_capture(now, channel, dropped + 1)
            }
            CaptureFailure::Dropped => self.fail(SequenceError::FrameDropped { channel }),
        }
        Ok(())
    }

    /// Time has passed: call at or after [`poll_timeout`](Self::poll_timeout) (early calls
    /// change nothing), and to complete [`Action::WaitUntil`].
    pub fn handle_timeout(&mut self, now: Instant) {
        if self.pending_action.is_some() {
            return;
        }
        match self.wait {
            Wait::LedSettle { until, channel } if now >= until => {
                self.wait = Wait::Nothing;
                self.start_focus(now, channel);
            }
            Wait::Pace { until, channel } if now >= until => {
                self.wait = Wait::Nothing;
                self.start_led(channel);
            }
            Wait::Focus { channel, deadline } if now >= deadline => {
                self.wait = Wait::Nothing;
                self.fail(SequenceError::FocusNotSettled {
                    target: channel.focus(),
                });
            }
            Wait::Frame { channel, deadline, .. } if now >= deadline => {
                self.wait = Wait::Nothing;
                self.fail(SequenceError::FrameTimeout { channel });
            }
            _ => {}
        }
    }

    /// Answer to [`Action::Capture`]: the frame, with the timestamp of the middle of its
    /// exposure on the caller's clock (`stamp`: the instant the frame's pose and tilt refer to),
    /// handed over at `now`. The frame is processed here (spot
    /// finding or chessboard detection and resection), so this call takes the processing time;
    /// the view is not kept. A frame after the deadline counts as a timeout; one stamped before
    /// the request plus half the exposure (its exposure began before the request) as stale.
    pub fn handle_frame<P: Pixel>(
        &mut self,
        now: Instant,
        stamp: Instant,
        view: &ImageView<'_, P>,
    ) -> Result<(), UnexpectedInput> {
        let (channel, deadline, earliest) = self.answer(|w| match w {
            Wait::Frame {
                channel,
                deadline,
                earliest,
                ..
            } => Some((channel, deadline, earliest)),
            _ => None,
        })?;
        if now > deadline {
            self.fail(SequenceError::FrameTimeout { channel });
            return Ok(());
        }
        if stamp < earliest {
            self.fail(SequenceError::StaleFrame { channel });
            return Ok(());
        }
        let r = match channel {
            Channel::Autocollimation => self.process_ac(stamp, view),
            Channel::Photogrammetry => self.process_pg(now, stamp, view),
        };
        if let Err(e) = r {
            self.fail(e);
        }
        Ok(())
    }

    // --- internal transitions ------------------------------------------------------------

    /// The one guard of every `handle_*` answer: the outstanding action must have been polled
    /// and the machine must be waiting for this kind of answer (`accept` picks it out of the
    /// wait state). Misuse leaves the state unchanged; an accepted answer clears the wait.
    fn answer<T>(&mut self, accept: impl FnOnce(Wait) -> Option<T>) -> Result<T, UnexpectedInput> {
        if self.pending_action.is_some() {
            return Err(UnexpectedInput);
        }
        let t = accept(self.wait).ok_or(UnexpectedInput)?;
        self.wait = Wait::Nothing;
        Ok(t)
    }

    fn fail(&mut self, e: SequenceError) {
        self.end(Ending::Failed(e));
    }

    fn end(&mut self, ending: Ending) {
        self.phase = Phase::Ending(ending);
        self.pending_action = Some(Action::Led { on: false });
        self.wait = Wait::Led { on: false, next: None };
    }

    fn start_led(&mut self, channel: Channel) {
        self.pending_action = Some(Action::Led { on: channel.led_on() });
        self.wait = Wait::Led {
            on: channel.led_on(),
            next: Some(channel),
        };
    }

    fn start_focus(&mut self, now: Instant, channel: Channel) {
        let settle_by = now + self.cfg.settle_timeout;
        self.pending_action = Some(Action::Focus {
            target: channel.focus(),
            settle_by,
        });
        self.wait = Wait::Focus {
            channel,
            deadline: settle_by,
        };
    }

    fn start_capture(&mut self, now: Instant, channel: Channel, dropped: u8) {
        let exposure = match channel {
            Channel::Autocollimation => self.cfg.exposure_ac,
            Channel::Photogrammetry => self.cfg.exposure_pg,
        };
        let deadline = now + exposure.saturating_add(self.cfg.capture_timeout);
        self.pending_action = Some(Action::Capture {
            channel,
            exposure,
            deadline,
        });
        self.wait = Wait::Frame {
            channel,
            deadline,
            earliest: now + exposure.half(),
            dropped,
        };
    }

    /// The next autocollimation frame, paced to `period`.
    fn next_ac(&mut self, now: Instant) {
        let until = self.cycle_start.map(|s| s + self.cfg.period);
        match until {
            Some(until) if !self.cfg.period.is_zero() && until > now => {
                self.pending_action = Some(Action::WaitUntil(until));
                self.wait = Wait::Pace {
                    until,
                    channel: Channel::Autocollimation,
                };
            }
            _ => self.start_led(Channel::Autocollimation),
        }
    }

    fn spot_error(&self, e: SpotError) -> SequenceError {
        match e {
            SpotError::NoSpot if self.seen_spot => SequenceError::SpotLost,
            SpotError::NoSpot => SequenceError::NoSpot,
            SpotError::SeveralSpots { count } => SequenceError::SeveralSpots { count },
            SpotError::Saturated { pixels } => SequenceError::SpotSaturated { pixels },
            e => SequenceError::Spot(e),
        }
    }

    /// The spot of an autocollimation frame: in the tracked region when there is one and its
    /// result passes the checks, else in the whole frame.
    fn search_spot<P: Pixel>(
        &mut self,
        stamp: Instant,
        view: &ImageView<'_, P>,
    ) -> Result<(Spot, SearchPath), SpotError> {
        let window = match self.cfg.run {
            RunMode::Continuous => {
                self.tracker
                    .spot_window(&self.cfg.tracking, stamp, view.origin(), view.width(), view.height())
            }
            RunMode::Single => None,
        };
        let mut path = SearchPath::FullFrame;
        if let Some(w) = window
            && let Ok(sub) = view.roi(w.roi)
        {
            // The background of the whole frame (a sparse grid, cheap): the region's spot is then
            // the full frame's.
            let bg = estimate_background(view);
            if let Ok(spot) = find_spot_with_background(&sub, &bg, &self.cfg.spot)
                && Tracker::spot_accepted(&w, &spot)
            {
                return Ok((spot, SearchPath::Tracked));
            }
            path = SearchPath::Reacquired;
        }
        find_spot(view, &self.cfg.spot).map(|s| (s, path))
    }

    fn process_ac<P: Pixel>(&mut self, stamp: Instant, view: &ImageView<'_, P>) -> Result<(), SequenceError> {
        let found = self.search_spot(stamp, view);
        let (spot, path) = match found {
            Ok(f) => f,
            Err(e) => {
                self.tracker.record_spot(stamp, SearchPath::FullFrame, None);
                return Err(self.spot_error(e));
            }
        };
        self.tracker.record_spot(stamp, path, Some(&spot));
        self.seen_spot = true;
        let reading = self
            .cfg
            .autocollimator
            .reading(&spot.centre(), &spot.covariance())
            .map_err(SequenceError::Autocollimation)?;
        let sample = AcSample {
            reading: TiltReading {
                theta_rad: reading.theta_rad,
                psi_rad: reading.psi_rad,
                covariance: reading.tilt_covariance,
                time: stamp,
            },
            spot,
            path,
        };
        match self.cfg.run {
            RunMode::Single => {
                self.ac_prev = Some(sample);
                self.start_led(Channel::Photogrammetry);
            }
            RunMode::Continuous => {
                if let (Some(pg), Some(prev)) = (self.pg_pending.take(), self.ac_prev) {
                    let gap = self.cfg.max_interpolation_gap;
                    let at = fusion::interpolate(&prev.reading, &sample.reading, pg.time, gap)
                        .map_err(|_| SequenceError::Interpolation)?;
                    let tilts = self.tilts(&at, true);
                    let ac_times = [prev.reading.time, sample.reading.time];
                    self.measurement = Some(self.fuse(tilts, &sample.spot, sample.path, pg, ac_times)?);
                }
                self.ac_prev = Some(sample);
                self.start_led(Channel::Photogrammetry);
            }
        }
        Ok(())
    }

    fn process_pg<P: Pixel>(
        &mut self,
        now: Instant,
        stamp: Instant,
        view: &ImageView<'_, P>,
    ) -> Result<(), SequenceError> {
        let board = self.artefact.board;
        let found = self.search_board(stamp, view);
        match &found {
            Ok((det, path)) if !det.ambiguous => {
                let corners = &self.buf.corners[..board.corners()];
                self.tracker.record_board(stamp, *path, Some((det, corners)));
            }
            _ => self.tracker.record_board(stamp, SearchPath::FullFrame, None),
        }
        let (det, path) = found.map_err(|e| match e {
            ChessboardError::NotFound => SequenceError::BoardNotFound,
            ChessboardError::PartiallyVisible { found, expected } => {
                SequenceError::BoardPartiallyVisible { found, expected }
            }
            ChessboardError::ScratchTooSmall { needed } => SequenceError::ScratchTooSmall { needed },
            e => SequenceError::Board(e),
        })?;
        if det.ambiguous {
            return Err(SequenceError::BoardAmbiguous);
        }
        let n = board.corners();
        for (p, c) in self.buf.pixels[..n].iter_mut().zip(&self.buf.corners[..n]) {
            *p = [c.x, c.y];
        }
        let sigma_px = match self.cfg.sigma_px {
            Some(s) => s,
            None => det.rms_sigma_px,
        };
        let pg = PgSample {
            time: stamp,
            detection: det,
            sigma_px,
            path,
        };
        match self.cfg.run {
            RunMode::Single => {
                let ac = self.ac_prev.ok_or(SequenceError::Interpolation)?;
                let tilts = self.tilts(&ac.reading, false);
                self.held = Some(self.fuse(tilts, &ac.spot, ac.path, pg, [ac.reading.time, ac.reading.time])?);
                self.end(Ending::Completed);
            }
            RunMode::Continuous => {
                self.pg_pending = Some(pg);
                self.next_ac(now);
            }
        }
        Ok(())
    }

    /// The board of a photogrammetry frame: the last board's corners refined again where they are
    /// predicted ([`chessboard::track`]) when there is a prediction and the result passes the
    /// checks, else the whole frame (see [`crate::tracking`]). The corner buffer holds the last
    /// good detection's corners whenever the tracker has a board (it is only written here).
    fn search_board<P: Pixel>(
        &mut self,
        stamp: Instant,
        view: &ImageView<'_, P>,
    ) -> Result<(Detection, SearchPath), ChessboardError> {
        let board = self.artefact.board;
        let prediction = match self.cfg.run {
            RunMode::Continuous => {
                self.tracker
                    .board_prediction(&self.cfg.tracking, stamp, view.origin(), view.width(), view.height())
            }
            RunMode::Single => None,
        };
        let mut path = SearchPath::FullFrame;
        if let Some(p) = prediction {
            if let Ok(det) = chessboard::track(view, board, &p.detection, p.shift_px, self.buf.corners) {
                let corners = &self.buf.corners[..board.corners()];
                if Tracker::tracked_accepted(&p, &det, corners) {
                    return Ok((det, SearchPath::Tracked));
                }
            }
            path = SearchPath::Reacquired;
        }
        chessboard::detect(view, board, self.buf.scratch, self.buf.corners).map(|d| (d, path))
    }

    /// The tilts of `reading` through the configured channel and characterisation.
    fn tilts(&self, reading: &TiltReading, interpolated: bool) -> Tilts {
        Tilts::new(reading, &self.cfg.autocollimator, self.cfg.sigma_tilt_rad, interpolated)
    }

    fn fuse(
        &mut self,
        tilts: Tilts,
        spot: &Spot,
        spot_path: SearchPath,
        pg: PgSample,
        ac_times: [Instant; 2],
    ) -> Result<Measurement, SequenceError> {
        let n = self.artefact.board.corners();
        let c = Correspondences::new(self.artefact.points_mm, &self.buf.pixels[..n]);
        let opts = ResectOptions::with_sigma(pg.sigma_px);
        let k = tilts.constraint(self.artefact.normal_artefact);
        // A flagged corner enters with its own (raised) sigma; a clean one with the declared
        // noise: its own sigma is an estimate from one window's residuals, noisier than the
        // board's noise model (and weighting by it would change every clean fit).
        for (st, corner) in self.buf.status[..n].iter_mut().zip(&self.buf.corners[..n]) {
            let own = if corner.quality.is_clean() {
                0.0
            } else {
                corner.sigma_px
            };
            *st = CornerStatus::with_sigma(own);
        }
        let storage = RobustStorage {
            weights: &mut self.buf.weights[..n],
            status: &mut self.buf.status[..n],
        };
        let rr = resect_robust(
            &self.cfg.camera,
            &c,
            self.cfg.mode.estimator(k),
            Start::ClosedForm,
            &opts,
            &self.cfg.robust,
            storage,
        )
        .map_err(SequenceError::Resection)?;
        let r = rr.resection;
        // The image's own tilt: a 6-DOF fit on the same corners and weights, from the pose
        // found (the measured tilt chooses the branch of the planar ambiguity).
        let image = match self.cfg.mode {
            Mode::SixDof => Some(r),
            _ => {
                let weighted = Correspondences::new(self.artefact.points_mm, &self.buf.pixels[..n]);
                let weighted = if self.buf.weights[..n].iter().all(|&w| w == 1.0) {
                    weighted
                } else {
                    weighted.with_weights(&self.buf.weights[..n])
                };
                resect(
                    &self.cfg.camera,
                    &weighted,
                    Estimator::SixDof,
                    Start::From(r.pose),
                    &opts,
                )
                .ok()
            }
        };
        let agreement = image.and_then(|i| {
            tilt_agreement(
                &i.pose,
                &i.covariance.frame_a,
                image_scale(i.chi2, i.dof),
                &self.artefact.normal_artefact,
                &tilts.normal_camera,
                tilts.sigma_used_rad,
            )
        });
        let m = Measurement {
            index: self.count,
            resection: r,
            tilts,
            spot: *spot,
            board: pg.detection,
            sigma_px: pg.sigma_px,
            screening: rr.screening,
            fit_test: Chi2Test::new(r.chi2, r.dof),
            agreement,
            ac_times,
            pg_time: pg.time,
            search: SearchPaths {
                spot: spot_path,
                board: pg.path,
            },
        };
        self.count += 1;
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_kinds_name_the_failing_part() {
        assert_eq!(SequenceError::SpotLost.kind(), ErrorKind::Autocollimation);
        assert_eq!(SequenceError::BoardAmbiguous.kind(), ErrorKind::Photogrammetry);
        assert_eq!(SequenceError::Interpolation.kind(), ErrorKind::Fusion);
        assert_eq!(SequenceError::LedFault { on: false }.kind(), ErrorKind::Hardware);
        assert_eq!(SequenceError::Stopped.kind(), ErrorKind::Stopped);
        assert_eq!(OfflineError::NoMeasurement.kind(), ErrorKind::Stopped);
        assert_eq!(OfflineError::NoMeasurement.sequence_error(), SequenceError::Stopped);
    }

    #[test]
    fn board_points_follow_the_pinned_frame() {
        let b = Board::new(3, 2);
        let mut p = [[0.0; 3]; 6];
        assert_eq!(board_points_mm(b, 10.0, &mut p), Some(6));
        assert_eq!(p[0], [-10.0, -5.0, 0.0]);
        assert_eq!(p[5], [10.0, 5.0, 0.0]);
        assert_eq!(board_points_mm(b, 10.0, &mut p[..5]), None);
    }
}
