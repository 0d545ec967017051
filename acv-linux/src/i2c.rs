//! The DW9714-style voice-coil lens of `acv-hal` ([`acv_hal::dw9714::Dw9714`]) on a Linux I²C
//! bus (`/dev/i2c-N`, the `i2c-dev` module), through linux-embedded-hal's `I2cdev`, which
//! implements embedded-hal 1.0's `I2c`. Settling is timed on `CLOCK_MONOTONIC`.

use std::path::Path;

use acv_hal::dw9714::{Dw9714, Dw9714Error, Dw9714Positions};
pub use linux_embedded_hal::I2cdev;

use crate::clock::LinuxClock;

/// The lens driver on a Linux I²C bus.
pub type LinuxDw9714 = Dw9714<I2cdev, LinuxClock>;

/// Why the lens driver could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LensOpenError {
    /// The bus node could not be opened.
    #[error("cannot open I2C bus {path}: {message}")]
    Bus {
        /// The node.
        path: String,
        /// What the OS said.
        message: String,
    },
    /// The calibration was refused (a code above 1023, a slew above 15).
    #[error("{0}")]
    Calibration(String),
}

/// Open the lens at `address` on the bus at `bus` with its calibrated codes, slew and settle
/// time. Nothing is written until the first move.
pub fn open_dw9714(
    bus: &Path,
    address: u8,
    positions: Dw9714Positions,
    slew: u8,
    settle_us: u64,
) -> Result<LinuxDw9714, LensOpenError> {
    let i2c = I2cdev::new(bus).map_err(|e| LensOpenError::Bus {
        path: bus.display().to_string(),
        message: e.to_string(),
    })?;
    Dw9714::new(i2c, LinuxClock, address, positions, slew, settle_us).map_err(|e| {
        LensOpenError::Calibration(match e {
            Dw9714Error::I2c(_) => "I2C".into(),
            e => e.to_string(),
        })
    })
}
