//! Tracking at frame rate: after a good measurement, search the next frame only where the board
//! and the spot can be, and fall back to the whole frame when that fails.
//!
//! ## The board: the tracked detector
//! The sequence does not search for the board again: [`Tracker::board_prediction`] gives the
//! last good detection and its predicted image shift (the hull centre's velocity times the
//! time since that frame), and [`chessboard::track`] refines each of its corners again on the
//! new frame from its own fitted model moved by that shift, with the detector's checks (see
//! there). [`Tracker::tracked_accepted`] then checks corner `(0, 0)` against its prediction and
//! the square size; any failure sends the frame to the whole-frame search
//! ([`SearchPath::Reacquired`]). There is no prediction (the whole frame is searched) when the
//! board with its outer squares is predicted to reach outside the frame, at the periodic check,
//! and after a loss. The region below ([`Tracker::board_window`]) is the search window of the
//! earlier tracked mode (the detector run on a window of the frame), kept for comparison.
//!
//! ## What is predicted
//! - **The board's region**: the hull of the last detection's corners (the projection of the
//!   board by the last pose, to within the fit's residuals) moved by the hull centre's velocity
//!   over the time since that frame, widened by
//!   `1.5 squares` (the outer squares lie one square beyond the inner corners, and the detector's
//!   window stage looks half a square further for lines past a board printed to its edge)
//!   `+ 8 d px` (the candidate ring's border on the working image decimated by `d`)
//!   `+ min_margin_px + motion_factor · |predicted shift| + 3 σ` (σ: the RMS corner
//!   uncertainty, the pose's U seen in the image).
//! - **The spot's region**: the last spot centre moved at the spot's velocity (the tilt rate
//!   seen on the sensor), a square of half-side `8 width + min_margin_px + motion_factor ·
//!   |shift| + 3 U`, at least [`MIN_SPOT_HALF_PX`] (the finder's background estimate needs
//!   a few thousand pixels).
//!
//! ## Why the board's region is a stripe on a large frame
//! The chessboard detector chooses its decimation `d` from the size of the view it is given
//! (`chessboard::decimation`: a working image about 800 px wide). A small window of a
//! 2448×2048 frame would be searched at `d = 1` instead of 3: a different working image,
//! a different first pass of the corner fits, and on the benchmark frame corners 7e-4 px away
//! from the full frame's and **twice the time** (the response over 9 times as many working
//! pixels, the first fit pass at full resolution). So the region is widened along the frame's
//! longer side until the detector picks the full frame's `d`, and its origin is put on a
//! multiple of `d`: the window's working image is then exactly the rows (or columns) of the full
//! frame's, the candidates, lattice and fits are the same, and the corners equal the full
//! frame's to the `f32` rounding of the candidate positions (2e-7 px on the benchmark frame;
//! the fits converge to 1e-5 px). On frames below 1600 px a side (`d = 1`) the region is the
//! tight box.
//!
//! ## What the tracker checks, and the trade-off
//! A tracked result is used only when it could not be a different board or spot than the full
//! frame would give:
//! - the predicted region (the board with its outer squares, or the spot's square) lies wholly
//!   inside the frame: a board leaving the frame is searched whole, so that the detector's own
//!   refusal ([`ChessboardError::PartiallyVisible`](crate::chessboard::ChessboardError)) comes;
//! - no corner lies within one square of a window edge that is not a frame edge (a larger
//!   lattice cut by the window, e.g. a second board beside the first, could otherwise pass for
//!   the board);
//! - corner `(0, 0)` is within the margin of its prediction (the same labelling: no 180° turn,
//!   no other board), and the square size within 20 % of the last;
//! - the spot is within the margin of its prediction;
//! - any refusal in the window (several boards, partial board, no spot, several spots …) sends
//!   the frame to the full-frame search, whose answer is final ([`SearchPath::Reacquired`]).
//!
//! What a window cannot see is a **second board or spot wholly outside it**, which the full frame
//! would refuse (`SeveralBoards`, `SeveralSpots`). Every [`TrackingConfig::full_frame_every`]-th
//! frame of each channel is therefore searched whole: such an intruder is refused at the latest
//! that many frames after it appears (at the default 8 and 20 measurements per second, 0.4 s).
//! Between those checks a tracked measurement is the measurement of the board it tracked. Set
//! `full_frame_every = 1` (or `enabled = false`) when no such latency is acceptable.
//!
//! Fixed sizes, no allocation: the state is a few numbers per channel.

use crate::chessboard::{self, Corner, Detection};
use crate::image::Roi;
use crate::math::sqrt;
use crate::spot::Spot;
use crate::time::Instant;

/// Smallest half-side of the spot's search window, px: `(2 · 32)²` = 4096 pixels for the
/// finder's background and noise estimate.
pub const MIN_SPOT_HALF_PX: f64 = 32.0;

/// Which search produced a frame's result.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SearchPath {
    /// The whole frame was searched (first frame, tracking off, the periodic check, or no usable
    /// prediction: the region reaches outside the frame or would not be smaller).
    #[default]
    FullFrame,
    /// Only the predicted region was searched and its result passed the checks.
    Tracked,
    /// The predicted region was searched and failed (refusal or a failed check); the whole frame
    /// was then searched and its answer is the one reported.
    Reacquired,
}

impl SearchPath {
    /// Name in reports: `full_frame`, `tracked`, `reacquired`.
    pub const fn name(self) -> &'static str {
        match self {
            SearchPath::FullFrame => "full_frame",
            SearchPath::Tracked => "tracked",
            SearchPath::Reacquired => "reacquired",
        }
    }
}

/// The search paths of one measurement's frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SearchPaths {
    /// The autocollimation frame whose spot is reported (the later bracketing one).
    pub spot: SearchPath,
    /// The photogrammetry frame.
    pub board: SearchPath,
}

/// Tracking settings (continuous mode only; a single measurement is always searched whole).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TrackingConfig {
    /// Search predicted regions at all.
    pub enabled: bool,
    /// Every this many frames of a channel, the whole frame is searched even when the prediction
    /// is good: the latency, in frames, with which a second board or spot outside the region is
    /// refused (≥ 1; 1 disables tracking).
    pub full_frame_every: u32,
    /// Margin per predicted pixel of motion (a constant-velocity prediction is off by the
    /// change of velocity; 1 allows the motion to double between frames).
    pub motion_factor: f64,
    /// Margin added to every region, px.
    pub min_margin_px: f64,
    /// A region larger than this fraction of the frame is not worth it: the whole frame is
    /// searched (and gives the full frame's result exactly).
    pub max_area_fraction: f64,
}

impl Default for TrackingConfig {
    /// On; the whole frame every 8th frame; margin `16 px + 1 × the predicted shift`; regions up
    /// to 60 % of the frame.
    fn default() -> Self {
        TrackingConfig {
            enabled: true,
            full_frame_every: 8,
            motion_factor: 1.0,
            min_margin_px: 16.0,
            max_area_fraction: 0.6,
        }
    }
}

impl TrackingConfig {
    /// Tracking off: every frame searched whole.
    pub fn off() -> Self {
        TrackingConfig {
            enabled: false,
            ..Self::default()
        }
    }

    /// True when every value is in range (`full_frame_every ≥ 1`, finite non-negative margins,
    /// `0 < max_area_fraction ≤ 1`).
    pub fn is_valid(&self) -> bool {
        self.full_frame_every >= 1
            && self.motion_factor.is_finite()
            && self.motion_factor >= 0.0
            && self.min_margin_px.is_finite()
            && self.min_margin_px >= 0.0
            && self.max_area_fraction > 0.0
            && self.max_area_fraction <= 1.0
    }
}

/// An axis-aligned box, px.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Box2 {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Box2 {
    fn centre(&self) -> (f64, f64) {
        (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))
    }
    fn shifted(&self, dx: f64, dy: f64) -> Self {
        Box2 {
            x0: self.x0 + dx,
            y0: self.y0 + dy,
            x1: self.x1 + dx,
            y1: self.y1 + dy,
        }
    }
    fn grown(&self, m: f64) -> Self {
        Box2 {
            x0: self.x0 - m,
            y0: self.y0 - m,
            x1: self.x1 + m,
            y1: self.y1 + m,
        }
    }
    fn inside(&self, width: usize, height: usize) -> bool {
        self.x0 >= 0.0 && self.y0 >= 0.0 && self.x1 <= (width - 1) as f64 && self.y1 <= (height - 1) as f64
    }
}

/// Position and velocity of one tracked thing.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Motion {
    time: Instant,
    /// Reference point (hull centre or spot centre), px.
    at: (f64, f64),
    /// px/µs, zero until two consecutive good frames (and after a reacquisition).
    velocity: (f64, f64),
}

impl Motion {
    fn next(prev: Option<Motion>, time: Instant, at: (f64, f64)) -> Motion {
        let velocity = match prev {
            Some(p) if time > p.time => {
                let dt = time.micros_since(p.time) as f64;
                ((at.0 - p.at.0) / dt, (at.1 - p.at.1) / dt)
            }
            _ => (0.0, 0.0),
        };
        Motion { time, at, velocity }
    }

    /// The predicted shift to `t`, px (zero for a time not after the last frame).
    fn shift_to(&self, t: Instant) -> (f64, f64) {
        if t <= self.time {
            return (0.0, 0.0);
        }
        let dt = t.micros_since(self.time) as f64;
        (self.velocity.0 * dt, self.velocity.1 * dt)
    }
}

fn norm2(v: (f64, f64)) -> f64 {
    sqrt(v.0 * v.0 + v.1 * v.1)
}

/// The last good board detection, for the next frame's prediction.
#[derive(Clone, Copy, Debug, PartialEq)]
struct BoardState {
    hull: Box2,
    /// Corner `(0, 0)`, px.
    first: (f64, f64),
    square_px: f64,
    sigma_px: f64,
    motion: Motion,
    /// The detection itself (its corners are the caller's: the sequence keeps them).
    detection: Detection,
}

/// The board's predicted motion for the tracked detector ([`chessboard::track`]): the shift of
/// the last detection to this frame and the detection to start from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardPrediction {
    /// Predicted image shift since the last detection, full-frame px.
    pub shift_px: (f64, f64),
    /// The last good detection (its corners are the caller's).
    pub detection: Detection,
    /// Predicted corner `(0, 0)`, full-frame px.
    first: (f64, f64),
    margin_px: f64,
    square_px: f64,
}

/// A predicted board region with what the checks of its result need.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardWindow {
    /// The region to search, in the view's coordinates.
    pub roi: Roi,
    /// Predicted corner `(0, 0)`, px (the view's coordinates).
    first: (f64, f64),
    /// The margin around the predicted hull, px.
    margin_px: f64,
    square_px: f64,
}

/// A predicted spot region.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpotWindow {
    /// The region to search, in the view's coordinates.
    pub roi: Roi,
    /// Predicted centre, full-frame px.
    centre: (f64, f64),
    margin_px: f64,
}

/// The last good spot.
#[derive(Clone, Copy, Debug, PartialEq)]
struct SpotState {
    width_px: f64,
    u_px: f64,
    motion: Motion,
}

/// The tracker of both channels: what the last good frames showed and how often the whole frame
/// was searched. Kept by the sequence; a new sequence starts untracked.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Tracker {
    board: Option<BoardState>,
    spot: Option<SpotState>,
    board_since_full: u32,
    spot_since_full: u32,
}

/// Round `v` down to a multiple of `d`.
fn floor_to(v: usize, d: usize) -> usize {
    v / d * d
}

/// The integer region covering `b` (clamped to the frame), origin on a multiple of `d`.
fn roi_of(b: &Box2, width: usize, height: usize, d: usize) -> Roi {
    let clamp = |v: f64, hi: usize| -> usize {
        if !(v > 0.0) {
            0
        } else if v >= hi as f64 {
            hi
        } else {
            v as usize
        }
    };
    let x0 = floor_to(clamp(libm::floor(b.x0), width), d);
    let y0 = floor_to(clamp(libm::floor(b.y0), height), d);
    let x1 = clamp(libm::ceil(b.x1) + 1.0, width);
    let y1 = clamp(libm::ceil(b.y1) + 1.0, height);
    Roi::new(x0, y0, x1.saturating_sub(x0), y1.saturating_sub(y0))
}

impl Tracker {
    /// An empty tracker: the next frames are searched whole.
    pub const fn new() -> Self {
        Tracker {
            board: None,
            spot: None,
            board_since_full: 0,
            spot_since_full: 0,
        }
    }

    /// Forget both channels (after a failure: the next frames are searched whole).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// The tracked board moved to `t`: its state, the predicted shift (px), its corners' hull in
    /// the coordinates of a `width × height` view at `origin`, and the margin (px) for the
    /// prediction's error; `None` when nothing is tracked, tracking is off, the periodic
    /// full-frame check is due, or the board with its outer squares is predicted to reach outside
    /// the view (where the detector's own refusal must come).
    fn board_moved(
        &self,
        cfg: &TrackingConfig,
        t: Instant,
        origin: (usize, usize),
        width: usize,
        height: usize,
    ) -> Option<(BoardState, (f64, f64), Box2, f64)> {
        let s = self.board?;
        if !cfg.enabled || self.board_since_full + 1 >= cfg.full_frame_every || width == 0 || height == 0 {
            return None;
        }
        let shift = s.motion.shift_to(t);
        let (ox, oy) = (origin.0 as f64, origin.1 as f64);
        let hull = s.hull.shifted(shift.0 - ox, shift.1 - oy);
        let margin = cfg.min_margin_px + cfg.motion_factor * norm2(shift) + 3.0 * s.sigma_px;
        if !hull.grown(s.square_px + margin).inside(width, height) {
            return None;
        }
        Some((s, shift, hull, margin))
    }

    /// The prediction for the tracked detector on a `width × height` view at `origin` taken at
    /// `t`; `None`: search the whole frame (nothing tracked, tracking off, the periodic
    /// full-frame check, or the board with its outer squares predicted to reach outside the
    /// frame, where the detector's own refusal must come). The checks are those of
    /// [`Tracker::board_window`] without the region (there is none: every corner is fitted where
    /// it is predicted).
    pub fn board_prediction(
        &self,
        cfg: &TrackingConfig,
        t: Instant,
        origin: (usize, usize),
        width: usize,
        height: usize,
    ) -> Option<BoardPrediction> {
        let (s, shift, _, margin) = self.board_moved(cfg, t, origin, width, height)?;
        Some(BoardPrediction {
            shift_px: shift,
            detection: s.detection,
            first: (s.first.0 + shift.0, s.first.1 + shift.1),
            margin_px: margin,
            square_px: s.square_px,
        })
    }

    /// True when the tracked detection `det` with `corners` (full-frame coordinates) is the
    /// predicted board: corner `(0, 0)` within the margin of its prediction and the square size
    /// within 20 % (the detector's own checks, [`chessboard::track`], come first).
    pub fn tracked_accepted(p: &BoardPrediction, det: &Detection, corners: &[Corner]) -> bool {
        let Some(first) = corners.first() else {
            return false;
        };
        let ratio = det.square_px / p.square_px;
        (0.8..=1.25).contains(&ratio) && norm2((first.x - p.first.0, first.y - p.first.1)) <= p.margin_px
    }

    /// Where to look for the board in a `width × height` view taken at `t`; `None`: search the
    /// whole frame (nothing tracked, tracking off, the periodic full-frame check, the board's
    /// predicted region reaches outside the frame, or the region would not be much smaller).
    pub fn board_window(
        &self,
        cfg: &TrackingConfig,
        t: Instant,
        origin: (usize, usize),
        width: usize,
        height: usize,
    ) -> Option<BoardWindow> {
        let (s, shift, hull, margin) = self.board_moved(cfg, t, origin, width, height)?;
        let d = chessboard::decimation(width, height);
        let (ox, oy) = (origin.0 as f64, origin.1 as f64);
        let grow = 1.5 * s.square_px + 8.0 * d as f64 + margin;
        let mut roi = roi_of(&hull.grown(grow), width, height, d);
        // Keep the full frame's decimation: widen along the longer side (see the module docs).
        if chessboard::decimation(roi.width, roi.height) != d {
            roi = if width >= height {
                Roi::new(0, roi.y, width, roi.height)
            } else {
                Roi::new(roi.x, 0, roi.width, height)
            };
        }
        let area = (roi.width * roi.height) as f64;
        if chessboard::decimation(roi.width, roi.height) != d
            || roi.width == 0
            || roi.height == 0
            || area > cfg.max_area_fraction * (width * height) as f64
        {
            return None;
        }
        Some(BoardWindow {
            roi,
            first: (s.first.0 + shift.0 - ox, s.first.1 + shift.1 - oy),
            margin_px: margin,
            square_px: s.square_px,
        })
    }

    /// True when the detection `corners` (full-frame coordinates; the first `count` are the
    /// board's) found in `w` of the view at `origin` is the tracked board: see the module
    /// documentation for the checks.
    pub fn board_accepted(
        w: &BoardWindow,
        det: &Detection,
        corners: &[Corner],
        origin: (usize, usize),
        width: usize,
        height: usize,
    ) -> bool {
        let Some(first) = corners.first() else {
            return false;
        };
        let (ox, oy) = (origin.0 as f64, origin.1 as f64);
        let ratio = det.square_px / w.square_px;
        if !(0.8..=1.25).contains(&ratio) {
            return false;
        }
        if norm2((first.x - ox - w.first.0, first.y - oy - w.first.1)) > w.margin_px {
            return false;
        }
        // One square clear of every window edge that is not a frame edge.
        let r = &w.roi;
        let sq = det.square_px;
        let lo_x = if r.x == 0 { f64::NEG_INFINITY } else { r.x as f64 + sq };
        let lo_y = if r.y == 0 { f64::NEG_INFINITY } else { r.y as f64 + sq };
        let hi_x = if r.x + r.width >= width {
            f64::INFINITY
        } else {
            (r.x + r.width) as f64 - sq
        };
        let hi_y = if r.y + r.height >= height {
            f64::INFINITY
        } else {
            (r.y + r.height) as f64 - sq
        };
        corners.iter().take(det.count).all(|c| {
            let (x, y) = (c.x - ox, c.y - oy);
            x >= lo_x && x <= hi_x && y >= lo_y && y <= hi_y
        })
    }

    /// Record the board of the frame at `t` (full-frame coordinates), found by `path`; `None`:
    /// the frame failed and the board is lost.
    pub fn record_board(&mut self, t: Instant, path: SearchPath, found: Option<(&Detection, &[Corner])>) {
        let Some((det, corners)) = found else {
            self.board = None;
            self.board_since_full = 0;
            return;
        };
        let corners = corners.get(..det.count).unwrap_or(corners);
        let Some(first) = corners.first() else {
            self.board = None;
            return;
        };
        let mut hull = Box2 {
            x0: f64::INFINITY,
            y0: f64::INFINITY,
            x1: f64::NEG_INFINITY,
            y1: f64::NEG_INFINITY,
        };
        for c in corners {
            hull.x0 = hull.x0.min(c.x);
            hull.y0 = hull.y0.min(c.y);
            hull.x1 = hull.x1.max(c.x);
            hull.y1 = hull.y1.max(c.y);
        }
        let ok = [hull.x0, hull.y0, hull.x1, hull.y1, det.square_px, det.rms_sigma_px]
            .iter()
            .all(|v| v.is_finite());
        if !ok {
            self.board = None;
            return;
        }
        // A reacquired board moved unlike the prediction (a jump, not a velocity): start again
        // from rest rather than extrapolate the jump.
        let prev = self.board.map(|b| b.motion).filter(|_| path != SearchPath::Reacquired);
        let motion = Motion::next(prev, t, hull.centre());
        self.board = Some(BoardState {
            hull,
            first: (first.x, first.y),
            square_px: det.square_px,
            sigma_px: det.rms_sigma_px,
            motion,
            detection: *det,
        });
        self.board_since_full = match path {
            SearchPath::Tracked => self.board_since_full + 1,
            _ => 0,
        };
    }

    /// Where to look for the spot in a `width × height` view taken at `t`; `None`: search the
    /// whole frame.
    pub fn spot_window(
        &self,
        cfg: &TrackingConfig,
        t: Instant,
        origin: (usize, usize),
        width: usize,
        height: usize,
    ) -> Option<SpotWindow> {
        let s = self.spot?;
        if !cfg.enabled || self.spot_since_full + 1 >= cfg.full_frame_every {
            return None;
        }
        let shift = s.motion.shift_to(t);
        let centre = (
            s.motion.at.0 + shift.0 - origin.0 as f64,
            s.motion.at.1 + shift.1 - origin.1 as f64,
        );
        let margin = cfg.min_margin_px + cfg.motion_factor * norm2(shift) + 3.0 * s.u_px;
        let half = (8.0 * s.width_px + margin).max(MIN_SPOT_HALF_PX);
        let b = Box2 {
            x0: centre.0 - half,
            y0: centre.1 - half,
            x1: centre.0 + half,
            y1: centre.1 + half,
        };
        if !b.inside(width, height) {
            return None;
        }
        let roi = roi_of(&b, width, height, 1);
        let area = (roi.width * roi.height) as f64;
        if roi.width == 0 || roi.height == 0 || area > cfg.max_area_fraction * (width * height) as f64 {
            return None;
        }
        Some(SpotWindow {
            roi,
            centre: (centre.0 + origin.0 as f64, centre.1 + origin.1 as f64),
            margin_px: margin,
        })
    }

    /// True when `spot` (full-frame coordinates, as the finder reports it) found in `w` is the
    /// tracked spot.
    pub fn spot_accepted(w: &SpotWindow, spot: &Spot) -> bool {
        norm2((spot.x_px - w.centre.0, spot.y_px - w.centre.1)) <= w.margin_px
    }

    /// Record the spot of the frame at `t` (full-frame coordinates), found by `path`; `None`:
    /// lost.
    pub fn record_spot(&mut self, t: Instant, path: SearchPath, found: Option<&Spot>) {
        let Some(spot) = found.filter(|s| s.x_px.is_finite() && s.y_px.is_finite() && s.width_px.is_finite()) else {
            self.spot = None;
            self.spot_since_full = 0;
            return;
        };
        let (ux, uy) = spot.uncertainty_px();
        let u = if ux > uy { ux } else { uy };
        let prev = self.spot.map(|s| s.motion).filter(|_| path != SearchPath::Reacquired);
        let motion = Motion::next(prev, t, (spot.x_px, spot.y_px));
        self.spot = Some(SpotState {
            width_px: spot.width_px,
            u_px: if u.is_finite() { u } else { 0.0 },
            motion,
        });
        self.spot_since_full = match path {
            SearchPath::Tracked => self.spot_since_full + 1,
            _ => 0,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(count: usize, square_px: f64) -> Detection {
        Detection {
            count,
            ambiguous: false,
            inverted: false,
            square_px,
            rms_sigma_px: 0.02,
            decimation: 1,
            flagged: 0,
            trimmed: Default::default(),
        }
    }

    fn grid(x0: f64, y0: f64, step: f64) -> [Corner; 6] {
        let mut c = [Corner::default(); 6];
        for (k, c) in c.iter_mut().enumerate() {
            c.x = x0 + step * (k % 3) as f64;
            c.y = y0 + step * (k / 3) as f64;
        }
        c
    }

    #[test]
    fn the_window_follows_the_motion_and_the_checks_hold() {
        let cfg = TrackingConfig::default();
        let mut t = Tracker::new();
        assert!(
            t.board_window(&cfg, Instant::from_micros(0), (0, 0), 1000, 800)
                .is_none()
        );
        let c0 = grid(300.0, 300.0, 20.0);
        t.record_board(
            Instant::from_micros(0),
            SearchPath::FullFrame,
            Some((&det(6, 20.0), &c0)),
        );
        let c1 = grid(310.0, 300.0, 20.0);
        t.record_board(
            Instant::from_micros(1000),
            SearchPath::FullFrame,
            Some((&det(6, 20.0), &c1)),
        );
        // Predicted at 2000 µs: 10 px further right.
        let w = t
            .board_window(&cfg, Instant::from_micros(2000), (0, 0), 1000, 800)
            .expect("window");
        assert_eq!(w.first, (320.0, 300.0));
        assert!(w.roi.x < 320 && w.roi.x + w.roi.width > 360);
        let c2 = grid(321.0, 300.5, 20.0);
        assert!(Tracker::board_accepted(&w, &det(6, 20.0), &c2, (0, 0), 1000, 800));
        // Another board (corner (0, 0) elsewhere), or one turned by 180°, is not the tracked one.
        let far = grid(320.0 + w.margin_px + 1.0, 300.0, 20.0);
        assert!(!Tracker::board_accepted(&w, &det(6, 20.0), &far, (0, 0), 1000, 800));
        let mut turned = c2;
        turned.reverse();
        assert!(!Tracker::board_accepted(&w, &det(6, 20.0), &turned, (0, 0), 1000, 800));
        assert!(!Tracker::board_accepted(&w, &det(6, 30.0), &c2, (0, 0), 1000, 800));
        // A board moving out of the frame is searched whole.
        assert!(
            t.board_window(&cfg, Instant::from_micros(100_000), (0, 0), 1000, 800)
                .is_none()
        );
    }

    #[test]
    fn the_whole_frame_is_searched_every_nth_frame_and_after_a_loss() {
        let cfg = TrackingConfig {
            full_frame_every: 3,
            ..TrackingConfig::default()
        };
        let mut t = Tracker::new();
        let c = grid(300.0, 300.0, 20.0);
        let d = det(6, 20.0);
        t.record_board(Instant::from_micros(0), SearchPath::FullFrame, Some((&d, &c)));
        assert!(
            t.board_window(&cfg, Instant::from_micros(1), (0, 0), 1000, 800)
                .is_some()
        );
        t.record_board(Instant::from_micros(1), SearchPath::Tracked, Some((&d, &c)));
        assert!(
            t.board_window(&cfg, Instant::from_micros(2), (0, 0), 1000, 800)
                .is_some()
        );
        t.record_board(Instant::from_micros(2), SearchPath::Tracked, Some((&d, &c)));
        assert!(
            t.board_window(&cfg, Instant::from_micros(3), (0, 0), 1000, 800)
                .is_none()
        );
        t.record_board(Instant::from_micros(3), SearchPath::FullFrame, Some((&d, &c)));
        assert!(
            t.board_window(&cfg, Instant::from_micros(4), (0, 0), 1000, 800)
                .is_some()
        );
        t.record_board(Instant::from_micros(4), SearchPath::FullFrame, None);
        assert!(
            t.board_window(&cfg, Instant::from_micros(5), (0, 0), 1000, 800)
                .is_none()
        );
        assert!(
            t.board_window(&TrackingConfig::off(), Instant::from_micros(5), (0, 0), 1000, 800)
                .is_none()
        );
    }

    #[test]
    fn a_large_frame_gets_a_stripe_with_its_decimation_and_phase() {
        let cfg = TrackingConfig::default();
        let mut t = Tracker::new();
        let c = grid(1000.0, 1001.0, 90.0);
        t.record_board(
            Instant::from_micros(0),
            SearchPath::FullFrame,
            Some((&det(6, 90.0), &c)),
        );
        let w = t
            .board_window(&cfg, Instant::from_micros(1), (0, 0), 2448, 2048)
            .expect("window");
        assert_eq!((w.roi.x, w.roi.width), (0, 2448));
        assert_eq!(w.roi.y % 3, 0);
        assert_eq!(chessboard::decimation(w.roi.width, w.roi.height), 3);
        assert!((w.roi.y as f64) < 1001.0 - 90.0 && (w.roi.y + w.roi.height) as f64 > 1091.0 + 90.0);
    }

    #[test]
    fn config_validation() {
        assert!(TrackingConfig::default().is_valid());
        for bad in [
            TrackingConfig {
                full_frame_every: 0,
                ..TrackingConfig::default()
            },
            TrackingConfig {
                motion_factor: f64::NAN,
                ..TrackingConfig::default()
            },
            TrackingConfig {
                max_area_fraction: 0.0,
                ..TrackingConfig::default()
            },
        ] {
            assert!(!bad.is_valid());
        }
    }
}
