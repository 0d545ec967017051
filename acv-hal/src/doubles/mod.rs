//! Test doubles that ship with the crate (feature `std`), none of which needs hardware or the
//! renderer.
//!
//! - [`SimClock`]: a virtual monotonic clock that is also the delay: waiting advances it, so
//!   tests of timeouts take no wall-clock time.
//! - [`replay::ReplaySensor`]: hands out recorded frames in order (from memory, or from PGM/PNG
//!   files, decoded by `acv-frames`).
//! - [`fault`]: wrappers around any sensor, LED or focus actuator that inject dropped frames,
//!   timeouts, stale frames, sensor faults, a stuck or failing focus and an LED that does not
//!   switch, following a shared, scripted [`fault::FaultPlan`].
//! - [`session`]: the replay of a recorded session (every clock reading, LED, focus, exposure
//!   and capture answer in order), which reproduces a recorded run bit for bit.
//! - [`ideal`]: an LED and a focus actuator that always work (for replay).
//!
//! The simulated instrument, which renders every frame from the true LED and focus state and a
//! scripted artefact trajectory, is `acv_sim::instrument`: it sits above the renderer, so it
//! lives there rather than pulling the renderer into this crate.

mod clock;
pub mod fault;
pub mod ideal;
pub mod replay;
pub mod session;

pub use clock::SimClock;
