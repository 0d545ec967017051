//! The instrument's monotonic clock.
//!
//! The sequence never reads a clock; the driver reads this one and hands the instants in. Frame
//! timestamps ([`crate::sensor::FrameInfo::timestamp`]) must be on the same clock. Waiting is
//! `embedded_hal::delay::DelayNs`.

use acv_core::time::Instant;

/// A monotonic microsecond clock (a free-running timer, `CLOCK_MONOTONIC`). It never fails and
/// never goes backwards.
pub trait Monotonic {
    /// The current instant.
    fn now(&mut self) -> Instant;
}

impl<T: Monotonic + ?Sized> Monotonic for &mut T {
    #[inline]
    fn now(&mut self) -> Instant {
        T::now(self)
    }
}
