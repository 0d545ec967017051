//! # acv-hal — the hardware seam of ACVISION
//!
//! The instrument's hardware is reached only through the traits defined here, on top of
//! `embedded-hal` 1.0, so that the measurement sequence of `acv-core`
//! ([`acv_core::sequence`]) runs unchanged on a Linux host (V4L2 + GPIO character device, in
//! `acv-linux`) and on smart-camera firmware:
//!
//! - [`sensor::ImageSensor`]: configure the frame format and the exposure, capture into a
//!   caller-owned buffer with a timeout, frame timestamps on the instrument's clock;
//! - the LED: a plain `embedded_hal::digital::OutputPin` (re-exported as [`Led`]);
//! - [`focus::FocusActuator`]: move to the infinity or working position, report settled;
//! - [`clock::Monotonic`]: the monotonic clock the sequence's [`Instant`]s come from (waits use
//!   `embedded_hal::delay::DelayNs`).
//!
//! Each trait family follows embedded-hal 1.0's pattern: an `ErrorType` with an associated
//! `Error` whose `kind()` maps the implementation's error onto a small `#[non_exhaustive]`
//! `ErrorKind`, and blanket implementations for `&mut T`.
//!
//! [`Instrument`] is the blocking driver: a thin loop that asks the sequence for its next
//! action, performs it on the hardware and feeds the answer back.
//!
//! With the `std` feature the crate ships test doubles ([`doubles`]): a simulated clock, a
//! replay sensor (frame files through `acv-frames`) and a fault injector. The simulated
//! instrument that renders frames is `acv_sim::instrument`, above this crate. Without features the crate is `no_std` and builds for
//! `thumbv7em-none-eabihf`; `defmt` derives `defmt::Format` for the error kinds and sends the
//! driver's trace of every action and answer to `defmt`, `log` sends it to the `log` crate (the
//! shim of `fmt.rs`; without either the trace compiles to nothing).
//!
//! [`dw9714::Dw9714`] is a focus actuator for DW9714-style voice-coil lens drivers over
//! `embedded_hal::i2c::I2c`.
//!
//! This crate sits directly above `acv-core` and below `acv-linux`; it never imports anything
//! above it.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]

// The logging shim's macros must be defined before the modules that use them.
mod fmt;

pub mod clock;
pub mod dw9714;
pub mod focus;
pub mod instrument;
pub mod sensor;

#[cfg(feature = "std")]
pub mod doubles;

pub use acv_core::time::{Duration, Instant};
pub use clock::Monotonic;
pub use dw9714::Dw9714;
pub use focus::FocusActuator;
pub use instrument::Instrument;
pub use sensor::ImageSensor;

/// The LED is a plain digital output: `embedded_hal::digital::OutputPin` (high = lit).
pub use embedded_hal::digital::OutputPin as Led;
