//! Test doubles that ship with the crate (feature `std`; [`sim`] needs feature `sim`).
//!
//! - [`SimClock`]: a virtual monotonic clock that is also the delay: waiting advances it, so
//!   tests of timeouts take no wall-clock time.
//! - [`replay::ReplaySensor`]: hands out recorded frames in order (from memory, or from PGM/PNG
//!   files with feature `sim`, decoded by acv-sim's readers).
//! - [`fault`]: wrappers around any sensor, LED or focus actuator that inject dropped frames,
//!   timeouts, stale frames, sensor faults, a stuck or failing focus and an LED that does not
//!   switch, following a shared, scripted [`fault::FaultPlan`].
//! - [`ideal`]: an LED and a focus actuator that always work (for replay).
//! - [`sim`]: the simulated instrument, which renders every frame with acv-sim from the true
//!   LED and focus state and a scripted artefact trajectory.

mod clock;
pub mod fault;
pub mod ideal;
pub mod replay;
#[cfg(feature = "sim")]
pub mod sim;

pub use clock::SimClock;
