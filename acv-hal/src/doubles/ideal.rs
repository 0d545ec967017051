//! An LED and a focus actuator that always work, for driving the sequence over a
//! [`super::replay::ReplaySensor`] (whose frames already show the right LED and focus state).

use std::convert::Infallible;

use acv_core::sequence::FocusTarget;
use acv_core::time::Instant;
use embedded_hal::digital::{self, OutputPin};

use super::SimClock;
use crate::focus::{self, FocusActuator};

/// An LED that remembers its state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IdealLed {
    /// Whether it is lit.
    pub lit: bool,
}

impl digital::ErrorType for IdealLed {
    type Error = Infallible;
}

impl OutputPin for IdealLed {
    fn set_low(&mut self) -> Result<(), Infallible> {
        self.lit = false;
        Ok(())
    }

    fn set_high(&mut self) -> Result<(), Infallible> {
        self.lit = true;
        Ok(())
    }
}

/// A focus actuator that settles `settle_us` after each move, on a [`SimClock`].
#[derive(Clone, Debug)]
pub struct IdealFocus {
    clock: SimClock,
    /// Settling time of a move, µs.
    pub settle_us: u64,
    /// The last commanded position.
    pub target: Option<FocusTarget>,
    done: Instant,
}

impl IdealFocus {
    /// An actuator on `clock` that settles in `settle_us`.
    pub fn new(clock: SimClock, settle_us: u64) -> Self {
        IdealFocus {
            done: clock.instant(),
            clock,
            settle_us,
            target: None,
        }
    }
}

impl focus::ErrorType for IdealFocus {
    type Error = Infallible;
}

impl FocusActuator for IdealFocus {
    fn move_to(&mut self, target: FocusTarget) -> Result<(), Infallible> {
        self.target = Some(target);
        self.done = self.clock.instant().add_micros(self.settle_us);
        Ok(())
    }

    fn is_settled(&mut self) -> Result<bool, Infallible> {
        Ok(self.clock.instant() >= self.done)
    }
}
