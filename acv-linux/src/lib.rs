//! # acv-linux — ACVISION's hardware traits on Linux
//!
//! The `acv-hal` traits on Linux kernel interfaces:
//!
//! - [`sensor::V4l2Sensor`]: the image sensor on a V4L2 capture device ([`v4l2::Camera`]):
//!   monochrome GREY / Y10 / Y12 / Y16, MMAP streaming, exposure and gain through V4L2 controls
//!   (a typed error where the device has none), `CLOCK_MONOTONIC` buffer timestamps corrected
//!   to the middle of the exposure, captures with a timeout that never return a frame exposed
//!   before the call;
//! - [`led::GpioLed`]: the LED on a GPIO line through the GPIO character device (uAPI v2);
//! - [`focus::V4l2Focus`]: the focus actuator on `V4L2_CID_FOCUS_ABSOLUTE` with a settle model;
//! - [`i2c::LinuxDw9714`]: the DW9714-style voice-coil lens of `acv-hal` on `/dev/i2c-N`
//!   (linux-embedded-hal's `I2cdev`);
//! - [`discover`]: the cameras, GPIO chips and I²C buses of the machine (`acv devices`);
//! - [`clock::LinuxClock`] / [`clock::LinuxDelay`]: the instrument's clock and waits.
//!
//! Top of the layer stack: it uses `acv-hal` and `acv-core`; nothing imports it but the host
//! tool. The only `unsafe` code is the V4L2 ioctl layer ([`v4l2::sys`]), allowed there alone.
//! The device tests run against the kernel's own drivers (vivid, and hid-cp2112 behind an
//! emulated CP2112 on `/dev/uhid`) in a VM: `bash acv-linux/vm/run.sh`.

pub mod clock;
pub mod discover;
pub mod focus;
pub mod i2c;
pub mod led;
pub mod sensor;
pub mod v4l2;

pub use acv_hal;
