//! Time on the caller's monotonic clock: [`Instant`] (a point) and [`Duration`] (a span), both
//! in whole microseconds.
//!
//! The core never reads a clock (see [`crate::sequence`]): the caller passes instants in, and the
//! configuration gives spans. Two types instead of bare `u32`/`u64` microsecond fields keep a
//! point and a span from being mixed up and give every timing value one width (`u64` µs: no
//! overflow in the instrument's lifetime). Arithmetic saturates, so a deadline far in the
//! future stays in the future and an instant never goes before the clock's origin.

/// A point on the caller's monotonic clock, microseconds since an arbitrary origin. The machine
/// only compares and adds instants; it never reads a clock. Frame timestamps must come from the
/// same clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Instant(u64);

impl Instant {
    /// The instant `us` microseconds after the clock's origin.
    pub const fn from_micros(us: u64) -> Self {
        Instant(us)
    }

    /// Microseconds since the clock's origin.
    pub const fn as_micros(self) -> u64 {
        self.0
    }

    /// `self + us` (saturating: a deadline far in the future stays in the future).
    pub const fn add_micros(self, us: u64) -> Self {
        Instant(self.0.saturating_add(us))
    }

    /// Microseconds from `earlier` to `self`, zero if `earlier` is later.
    pub const fn micros_since(self, earlier: Instant) -> u64 {
        self.0.saturating_sub(earlier.0)
    }

    /// `self + d` (saturating, like [`add_micros`](Self::add_micros)).
    pub const fn add(self, d: Duration) -> Self {
        self.add_micros(d.0)
    }

    /// The span from `earlier` to `self`, zero if `earlier` is later.
    pub const fn duration_since(self, earlier: Instant) -> Duration {
        Duration(self.micros_since(earlier))
    }
}

impl core::ops::Add<Duration> for Instant {
    type Output = Instant;

    /// Saturating, see [`Instant::add`].
    fn add(self, d: Duration) -> Instant {
        Instant::add(self, d)
    }
}

impl core::fmt::Display for Instant {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} µs", self.0)
    }
}

/// A span of time in microseconds: exposures, timeouts, settling and pacing of the sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Duration(u64);

impl Duration {
    /// No time at all (in the configuration: "none" / "as fast as possible").
    pub const ZERO: Duration = Duration(0);

    /// A span of `us` microseconds.
    pub const fn from_micros(us: u64) -> Self {
        Duration(us)
    }

    /// A span of `ms` milliseconds (saturating).
    pub const fn from_millis(ms: u64) -> Self {
        Duration(ms.saturating_mul(1_000))
    }

    /// The span in microseconds.
    pub const fn as_micros(self) -> u64 {
        self.0
    }

    /// True for [`Duration::ZERO`].
    pub const fn is_zero(self) -> bool {
        self.0 == 0
    }

    /// `self + other` (saturating).
    pub const fn saturating_add(self, other: Duration) -> Self {
        Duration(self.0.saturating_add(other.0))
    }

    /// Half the span, rounded down (the middle of an exposure).
    pub const fn half(self) -> Self {
        Duration(self.0 / 2)
    }
}

impl core::fmt::Display for Duration {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} µs", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instants_saturate() {
        let t = Instant::from_micros(u64::MAX - 1);
        assert_eq!(t.add_micros(10).as_micros(), u64::MAX);
        assert_eq!((t + Duration::from_micros(10)).as_micros(), u64::MAX);
        assert_eq!(Instant::from_micros(5).micros_since(Instant::from_micros(9)), 0);
        assert_eq!(
            Instant::from_micros(5).duration_since(Instant::from_micros(9)),
            Duration::ZERO
        );
        assert_eq!(Duration::from_millis(3).as_micros(), 3_000);
        assert_eq!(Duration::from_micros(7).half().as_micros(), 3);
    }
}
