//! The instrument's clock and delay on Linux: `CLOCK_MONOTONIC`, the clock V4L2 stamps buffers
//! with (`V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`), so frame timestamps and the sequence's instants
//! compare directly.

use acv_hal::Instant;

/// `CLOCK_MONOTONIC` now, µs (0 if the clock cannot be read, which Linux does not allow to
/// happen for this clock).
pub fn monotonic_us() -> u64 {
    match nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC) {
        Ok(t) => (t.tv_sec().max(0) as u64)
            .saturating_mul(1_000_000)
            .saturating_add((t.tv_nsec().max(0) as u64) / 1000),
        Err(_) => 0,
    }
}

/// The `acv-hal` monotonic clock on `CLOCK_MONOTONIC`.
#[derive(Clone, Copy, Debug, Default)]
pub struct LinuxClock;

impl acv_hal::Monotonic for LinuxClock {
    fn now(&mut self) -> Instant {
        Instant::from_micros(monotonic_us())
    }
}

/// `embedded_hal::delay::DelayNs` by `std::thread::sleep` (sleeps at least as long as asked).
#[derive(Clone, Copy, Debug, Default)]
pub struct LinuxDelay;

impl embedded_hal::delay::DelayNs for LinuxDelay {
    fn delay_ns(&mut self, ns: u32) {
        std::thread::sleep(std::time::Duration::from_nanos(ns as u64));
    }
}
