//! # acv-hal — the hardware seam of ACVISION
//!
//! The instrument's hardware (image sensor, in-line LED, focus actuator) is reached only through
//! traits defined here, on top of `embedded-hal` 1.0, so that the same measurement sequence in
//! `acv-core` runs on a Linux host (V4L2 + GPIO character device, in `acv-linux`) and on smart
//! camera firmware.
//!
//! This crate sits directly above `acv-core` and below `acv-linux`; it never imports anything
//! above it. The sensor and focus traits and the blocking `Instrument` driver arrive with the
//! instrument issue; until then the crate re-exports the one trait the LED already uses.
#![no_std]
#![forbid(unsafe_code)]

/// The LED is a plain digital output: `embedded_hal::digital::OutputPin`.
pub use embedded_hal::digital::OutputPin as Led;
