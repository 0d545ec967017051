//! The focus actuator over a V4L2 focus control (`V4L2_CID_FOCUS_ABSOLUTE` by default), with a
//! settle model.
//!
//! V4L2 has no "move done" report for most lenses: `S_CTRL` returns when the command is sent,
//! and a voice coil or liquid lens then needs time to settle. [`SettleModel`] gives that time
//! from the travel (`base_us + per_unit_us · |Δ|`, at most `max_us`), and [`SettleTracker`]
//! answers "settled?" from it. Where the driver marks the control volatile (the value is read
//! from the hardware, e.g. a lens with a position sensor), a settled answer also needs the
//! read-back to equal the command; a lens that has not arrived `stuck_margin_us` after its
//! modelled settle time is a fault (a stuck focus), not an endless wait.

use acv_hal::Instant;
use acv_hal::focus::{ErrorKind, FocusTarget};

use crate::v4l2::{CID_FOCUS_ABSOLUTE, CID_FOCUS_AUTO, CameraError, ControlNode, CtrlDesc};

/// Settle time of a focus move.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettleModel {
    /// Fixed part, µs (driver latency, ringing of a voice coil).
    pub base_us: u64,
    /// Time per control unit of travel, µs.
    pub per_unit_us: f64,
    /// Upper bound, µs (also used for the first move, whose start position is unknown).
    pub max_us: u64,
}

impl SettleModel {
    /// Settle time of a move from `from` (`None`: unknown) to `to`, µs.
    pub fn settle_us(&self, from: Option<i32>, to: i32) -> u64 {
        match from {
            None => self.max_us,
            Some(f) => {
                let travel = (to as i64 - f as i64).unsigned_abs() as f64;
                let t = self.base_us as f64 + self.per_unit_us.max(0.0) * travel;
                if t.is_finite() {
                    (t as u64).min(self.max_us)
                } else {
                    self.max_us
                }
            }
        }
    }
}

/// The two calibrated positions, in the control's units.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FocusPositions {
    /// Focus at infinity (autocollimation).
    pub infinity: i32,
    /// Focus on the artefact (photogrammetry).
    pub working: i32,
}

impl FocusPositions {
    /// The position of `target`.
    pub fn of(&self, target: FocusTarget) -> i32 {
        match target {
            FocusTarget::Infinity => self.infinity,
            FocusTarget::Working => self.working,
        }
    }
}

/// Why a focus operation failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum FocusError {
    /// A calibrated position is outside the control's range.
    #[error("focus position {position} is outside the control's range {min}..={max}")]
    OutOfRange {
        /// The position.
        position: i32,
        /// The control's minimum.
        min: i32,
        /// The control's maximum.
        max: i32,
    },
    /// The lens did not reach the commanded position.
    #[error("focus stuck: commanded {commanded}, still at {actual} {late_us} µs after the modelled settle time")]
    Stuck {
        /// Commanded position.
        commanded: i32,
        /// Read-back position.
        actual: i32,
        /// How long after the modelled settle time, µs.
        late_us: u64,
    },
    /// The V4L2 node failed (no focus control, refused value, disconnected).
    #[error(transparent)]
    Device(#[from] CameraError),
}

impl acv_hal::focus::Error for FocusError {
    fn kind(&self) -> ErrorKind {
        match self {
            FocusError::OutOfRange { .. } => ErrorKind::OutOfRange,
            FocusError::Device(CameraError::OutOfRange { .. }) => ErrorKind::OutOfRange,
            FocusError::Stuck { .. } => ErrorKind::Fault,
            // A node without the control is a configuration error, not a failing actuator.
            FocusError::Device(CameraError::NoSuchControl { .. }) => ErrorKind::Other,
            FocusError::Device(_) => ErrorKind::Fault,
        }
    }
}

/// The state of the last move, independent of the device (unit-testable with any instants).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettleTracker {
    model: SettleModel,
    stuck_margin_us: u64,
    last: Option<i32>,
    commanded: Option<(i32, Instant, u64)>,
}

impl SettleTracker {
    /// A tracker with no move yet (the lens position is unknown).
    pub fn new(model: SettleModel, stuck_margin_us: u64) -> Self {
        SettleTracker {
            model,
            stuck_margin_us,
            last: None,
            commanded: None,
        }
    }

    /// Records a move to `to` commanded at `now`; returns its settle time, µs.
    pub fn commanded(&mut self, to: i32, now: Instant) -> u64 {
        let from = match self.commanded {
            Some((p, _, _)) => Some(p),
            None => self.last,
        };
        let t = self.model.settle_us(from, to);
        self.commanded = Some((to, now, t));
        t
    }

    /// Whether the last move has settled at `now`, given the read-back position (`None`: the
    /// device cannot report it). No move commanded yet counts as settled.
    pub fn settled(&mut self, now: Instant, readback: Option<i32>) -> Result<bool, FocusError> {
        let Some((to, start, t)) = self.commanded else {
            return Ok(true);
        };
        let due = start.add_micros(t);
        if now < due {
            return Ok(false);
        }
        match readback {
            Some(actual) if actual != to => {
                let late_us = now.micros_since(due);
                if late_us > self.stuck_margin_us {
                    Err(FocusError::Stuck {
                        commanded: to,
                        actual,
                        late_us,
                    })
                } else {
                    Ok(false)
                }
            }
            _ => {
                self.last = Some(to);
                Ok(true)
            }
        }
    }
}

/// Default stuck margin: how long past its modelled settle time a volatile lens may still be on
/// its way, µs.
pub const DEFAULT_STUCK_MARGIN_US: u64 = 200_000;

/// The focus actuator on a V4L2 control.
#[derive(Debug)]
pub struct V4l2Focus {
    node: ControlNode,
    desc: CtrlDesc,
    positions: FocusPositions,
    tracker: SettleTracker,
}

impl V4l2Focus {
    /// The actuator on `V4L2_CID_FOCUS_ABSOLUTE` of `node` (switching continuous autofocus off
    /// where the device has it). Both positions must be inside the control's range.
    pub fn new(node: ControlNode, positions: FocusPositions, model: SettleModel) -> Result<Self, FocusError> {
        if node.controls().query(CID_FOCUS_AUTO)?.is_some() {
            node.controls().set_checked("continuous autofocus", CID_FOCUS_AUTO, 0)?;
        }
        V4l2Focus::with_control(node, CID_FOCUS_ABSOLUTE, positions, model)
    }

    /// The actuator on any integer control `id` of `node` (a lens driver with a private
    /// control, or a test control).
    pub fn with_control(
        node: ControlNode,
        id: u32,
        positions: FocusPositions,
        model: SettleModel,
    ) -> Result<Self, FocusError> {
        let desc = node
            .controls()
            .query(id)?
            .ok_or(CameraError::NoSuchControl { what: "focus", id })?;
        for p in [positions.infinity, positions.working] {
            if p < desc.minimum || p > desc.maximum {
                return Err(FocusError::OutOfRange {
                    position: p,
                    min: desc.minimum,
                    max: desc.maximum,
                });
            }
        }
        Ok(V4l2Focus {
            node,
            desc,
            positions,
            tracker: SettleTracker::new(model, DEFAULT_STUCK_MARGIN_US),
        })
    }

    /// Sets how long past its modelled settle time a volatile lens may still be moving, µs.
    pub fn set_stuck_margin_us(&mut self, us: u64) {
        self.tracker.stuck_margin_us = us;
    }

    /// The control's description.
    pub fn control(&self) -> &CtrlDesc {
        &self.desc
    }

    /// The node.
    pub fn node(&self) -> &ControlNode {
        &self.node
    }

    fn readback(&self) -> Result<Option<i32>, FocusError> {
        if self.desc.flags & crate::v4l2::sys::CTRL_FLAG_VOLATILE != 0 {
            Ok(Some(self.node.controls().get(self.desc.id)?))
        } else {
            Ok(None)
        }
    }
}

impl acv_hal::focus::ErrorType for V4l2Focus {
    type Error = FocusError;
}

impl acv_hal::focus::FocusActuator for V4l2Focus {
    fn move_to(&mut self, target: FocusTarget) -> Result<(), FocusError> {
        let p = self.positions.of(target);
        self.node.controls().set_checked("focus", self.desc.id, p as i64)?;
        self.tracker
            .commanded(p, Instant::from_micros(crate::clock::monotonic_us()));
        Ok(())
    }

    fn is_settled(&mut self) -> Result<bool, FocusError> {
        let rb = self.readback()?;
        self.tracker
            .settled(Instant::from_micros(crate::clock::monotonic_us()), rb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODEL: SettleModel = SettleModel {
        base_us: 2_000,
        per_unit_us: 10.0,
        max_us: 30_000,
    };

    #[test]
    fn settle_time_grows_with_travel_and_is_bounded() {
        assert_eq!(MODEL.settle_us(Some(100), 100), 2_000);
        assert_eq!(MODEL.settle_us(Some(100), 600), 7_000);
        assert_eq!(MODEL.settle_us(Some(600), 100), 7_000);
        assert_eq!(MODEL.settle_us(Some(0), 1023), 12_230);
        assert_eq!(MODEL.settle_us(Some(i32::MIN), i32::MAX), 30_000);
        assert_eq!(MODEL.settle_us(None, 5), 30_000, "unknown start: the bound");
    }

    #[test]
    fn tracker_waits_for_the_model_then_for_the_lens() {
        let t0 = Instant::from_micros(1_000_000);
        let mut tr = SettleTracker::new(MODEL, 50_000);
        assert_eq!(tr.settled(t0, None), Ok(true), "nothing commanded");
        assert_eq!(tr.commanded(300, t0), 30_000, "first move: unknown start");
        assert_eq!(tr.settled(t0.add_micros(29_999), Some(300)), Ok(false));
        assert_eq!(tr.settled(t0.add_micros(30_000), Some(300)), Ok(true));
        // Second move: 200 units from 300.
        let t1 = t0.add_micros(100_000);
        assert_eq!(tr.commanded(100, t1), 4_000);
        assert_eq!(
            tr.settled(t1.add_micros(4_000), Some(250)),
            Ok(false),
            "lens still travelling"
        );
        assert_eq!(tr.settled(t1.add_micros(54_000), Some(250)), Ok(false), "at the margin");
        assert_eq!(
            tr.settled(t1.add_micros(54_001), Some(250)),
            Err(FocusError::Stuck {
                commanded: 100,
                actual: 250,
                late_us: 50_001
            })
        );
        // Without a read-back the model alone decides.
        let t2 = t1.add_micros(1_000_000);
        assert_eq!(tr.commanded(300, t2), 4_000);
        assert_eq!(tr.settled(t2.add_micros(3_999), None), Ok(false));
        assert_eq!(tr.settled(t2.add_micros(4_000), None), Ok(true));
    }

    #[test]
    fn error_kinds() {
        use acv_hal::focus::Error as _;
        let e = FocusError::OutOfRange {
            position: 2000,
            min: 0,
            max: 1023,
        };
        assert_eq!(e.kind(), ErrorKind::OutOfRange);
        let e = FocusError::Stuck {
            commanded: 1,
            actual: 2,
            late_us: 3,
        };
        assert_eq!(e.kind(), ErrorKind::Fault);
        assert_eq!(FocusError::Device(CameraError::Disconnected).kind(), ErrorKind::Fault);
        let missing = CameraError::NoSuchControl { what: "focus", id: 1 };
        assert_eq!(FocusError::Device(missing).kind(), ErrorKind::Other);
    }
}
