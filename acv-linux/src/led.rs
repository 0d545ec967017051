//! The in-line LED on a GPIO line, through the GPIO character device (uAPI v2, `gpiocdev`).
//!
//! [`GpioLed`] is an `embedded_hal::digital::OutputPin` (high = lit, the `acv-hal` convention)
//! and a `StatefulOutputPin` whose state is read back from the line (`GPIO_V2_LINE_GET_VALUES`,
//! which asks the chip), so an LED driver that does not follow shows up as a read-back
//! mismatch rather than being assumed. Polarity is the kernel's job: an active-low LED is
//! requested active-low, and "lit" stays logical high. The LED is switched off when the value
//! is dropped, so no ending of a program leaves it lit.
//!
//! Why `gpiocdev` and not `linux-embedded-hal`'s `CdevPin`: `CdevPin` (0.5) sits on the
//! deprecated uAPI v1 (`gpio-cdev`, which kernels may build without, `CONFIG_GPIO_CDEV_V1`),
//! reports every failure as `ErrorKind::Other` without the errno, and inverts active-low lines a
//! second time on top of the kernel's inversion. `gpiocdev` speaks v2, is maintained, finds
//! lines by name and returns the errno. `CdevPin` still works as the LED unchanged, since the
//! `acv-hal` LED is any `OutputPin`.

use std::path::{Path, PathBuf};

use gpiocdev::line::Value;

/// Why a GPIO operation failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum GpioError {
    /// No line with this name on any chip.
    #[error("no GPIO line named {0:?}")]
    NoSuchLine(String),
    /// No chip with this label.
    #[error("no GPIO chip labelled {0:?}")]
    NoSuchChip(String),
    /// The chip has fewer lines.
    #[error("GPIO chip {chip} has {lines} lines, no line {offset}")]
    NoSuchOffset {
        /// The chip.
        chip: PathBuf,
        /// Its line count.
        lines: u32,
        /// The offset asked for.
        offset: u32,
    },
    /// The GPIO character device refused (busy line, permissions, I/O to the chip).
    #[error("GPIO: {0}")]
    Cdev(#[from] gpiocdev::Error),
}

impl embedded_hal::digital::Error for GpioError {
    fn kind(&self) -> embedded_hal::digital::ErrorKind {
        embedded_hal::digital::ErrorKind::Other
    }
}

/// How the LED is wired.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Polarity {
    /// Line high = LED lit.
    #[default]
    ActiveHigh,
    /// Line low = LED lit (LED to the supply, line sinking).
    ActiveLow,
}

/// The LED on one requested GPIO line (held for the lifetime of the value).
#[derive(Debug)]
pub struct GpioLed {
    req: gpiocdev::Request,
    offset: u32,
}

/// The consumer name the line is requested under (shown by `gpioinfo`).
pub const CONSUMER: &str = "acvision-led";

impl GpioLed {
    /// Requests line `offset` of the chip at `chip` (e.g. `/dev/gpiochip0`) as an output, LED
    /// off.
    pub fn open(chip: impl AsRef<Path>, offset: u32, polarity: Polarity) -> Result<GpioLed, GpioError> {
        let chip = chip.as_ref();
        let info = gpiocdev::chip::Chip::from_path(chip)?.info()?;
        if offset >= info.num_lines {
            return Err(GpioError::NoSuchOffset {
                chip: chip.to_path_buf(),
                lines: info.num_lines,
                offset,
            });
        }
        let mut b = gpiocdev::Request::builder();
        b.on_chip(chip).with_consumer(CONSUMER).with_line(offset);
        match polarity {
            Polarity::ActiveHigh => b.as_active_high(),
            Polarity::ActiveLow => b.as_active_low(),
        };
        b.as_output(Value::Inactive);
        Ok(GpioLed {
            req: b.request()?,
            offset,
        })
    }

    /// Requests the line named `name` (device tree `gpio-line-names`, or a chip driver's
    /// names), LED off.
    pub fn by_line_name(name: &str, polarity: Polarity) -> Result<GpioLed, GpioError> {
        let line = gpiocdev::find_named_line(name).ok_or_else(|| GpioError::NoSuchLine(name.to_owned()))?;
        GpioLed::open(&line.chip, line.info.offset, polarity)
    }

    /// Requests line `offset` of the first chip labelled `label` (e.g. `cp2112_gpio`), LED off.
    pub fn by_chip_label(label: &str, offset: u32, polarity: Polarity) -> Result<GpioLed, GpioError> {
        let chip = find_chip(label)?;
        GpioLed::open(chip, offset, polarity)
    }

    /// The chip the line is on.
    pub fn chip_path(&self) -> PathBuf {
        self.req.chip_path()
    }

    /// The line's offset on its chip.
    pub fn offset(&self) -> u32 {
        self.offset
    }

    /// Switches the LED.
    pub fn set_lit(&mut self, lit: bool) -> Result<(), GpioError> {
        let v = if lit { Value::Active } else { Value::Inactive };
        self.req.set_value(self.offset, v)?;
        Ok(())
    }

    /// Whether the line reads back lit (the chip's report of the line, not a cached value).
    pub fn is_lit(&self) -> Result<bool, GpioError> {
        Ok(self.req.value(self.offset)? == Value::Active)
    }
}

/// The path of the first GPIO chip whose label is `label`.
pub fn find_chip(label: &str) -> Result<PathBuf, GpioError> {
    let chips = match gpiocdev::chip::chips() {
        Ok(c) => c,
        Err(gpiocdev::Error::NoGpioChips()) => Vec::new(),
        Err(e) => return Err(e.into()),
    };
    for p in chips {
        if gpiocdev::chip::Chip::from_path(&p)
            .and_then(|c| c.info())
            .is_ok_and(|info| info.label == label)
        {
            return Ok(p);
        }
    }
    Err(GpioError::NoSuchChip(label.to_owned()))
}

impl Drop for GpioLed {
    fn drop(&mut self) {
        // The line keeps its last value after release on most chips: leave it dark.
        let _ = self.req.set_value(self.offset, Value::Inactive);
    }
}

impl embedded_hal::digital::ErrorType for GpioLed {
    type Error = GpioError;
}

impl embedded_hal::digital::OutputPin for GpioLed {
    fn set_low(&mut self) -> Result<(), GpioError> {
        self.set_lit(false)
    }

    fn set_high(&mut self) -> Result<(), GpioError> {
        self.set_lit(true)
    }
}

impl embedded_hal::digital::StatefulOutputPin for GpioLed {
    fn is_set_high(&mut self) -> Result<bool, GpioError> {
        self.is_lit()
    }

    fn is_set_low(&mut self) -> Result<bool, GpioError> {
        self.is_lit().map(|l| !l)
    }
}
