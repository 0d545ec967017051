use std::cell::Cell;
use std::rc::Rc;

use acv_core::time::Instant;
use embedded_hal::delay::DelayNs;

use crate::clock::Monotonic;

/// A virtual monotonic clock shared by the simulated parts (clones share one time). As a
/// `DelayNs` it advances the time instead of sleeping; sensors advance it by their exposure
/// and readout.
#[derive(Clone, Debug, Default)]
pub struct SimClock(Rc<Cell<u64>>);

impl SimClock {
    /// A clock at `start_us`.
    pub fn new(start_us: u64) -> Self {
        SimClock(Rc::new(Cell::new(start_us)))
    }

    /// The current instant.
    pub fn instant(&self) -> Instant {
        Instant::from_micros(self.0.get())
    }

    /// Let `us` microseconds pass.
    pub fn advance_us(&self, us: u64) {
        self.0.set(self.0.get().saturating_add(us));
    }
}

impl Monotonic for SimClock {
    fn now(&mut self) -> Instant {
        self.instant()
    }
}

impl DelayNs for SimClock {
    fn delay_ns(&mut self, ns: u32) {
        // Round up: a delay is at least as long as asked.
        self.advance_us((ns as u64).div_ceil(1000));
    }
}
