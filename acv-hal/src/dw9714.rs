//! A DW9714-style voice-coil lens driver on I²C: the focus actuator of small camera modules.
//!
//! The DW9714 (and its register-compatible kin) takes one 16-bit word per move, sent MSB first
//! as two bytes to its 7-bit address ([`DEFAULT_ADDRESS`], `0x0C`):
//!
//! ```text
//! bit 15     14     13 … 4           3 … 0
//!     PD     FLAG   D[9:0] (code)    S[3:0] (slew / step mode)
//! ```
//!
//! `PD = 1` powers the output stage down (the lens falls back to its rest position), `D` is the
//! 10-bit coil current code (0 … 1023) and `S` the slew setting. The chip has no "arrived"
//! report, so [`Dw9714`] declares a move settled `settle_us` after the write, on the
//! instrument's monotonic clock (the coil's step response plus ringing; calibrate it with the
//! lens, see `docs/run.md`). The two calibrated codes ([`Dw9714Positions`]) are checked against
//! the 10-bit range when the driver is made, so a bad calibration is refused before any move.
//!
//! The driver is generic over `embedded_hal::i2c::I2c` and `no_std`: on Linux it runs over
//! linux-embedded-hal's `I2cdev` (`/dev/i2c-N`, see `acv-linux`), on firmware over the MCU's
//! I²C peripheral.

use acv_core::sequence::FocusTarget;
use acv_core::time::Instant;
use embedded_hal::i2c::I2c;

use crate::clock::Monotonic;
use crate::focus::{self, ErrorKind, FocusActuator};

/// The DW9714's 7-bit I²C address.
pub const DEFAULT_ADDRESS: u8 = 0x0C;

/// The largest code of the 10-bit current DAC.
pub const MAX_CODE: u16 = 1023;

/// The two calibrated positions, as 10-bit codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Dw9714Positions {
    /// Code that focuses at infinity (autocollimation).
    pub infinity: u16,
    /// Code that focuses on the artefact (photogrammetry).
    pub working: u16,
}

impl Dw9714Positions {
    /// The code of `target`.
    pub const fn of(&self, target: FocusTarget) -> u16 {
        match target {
            FocusTarget::Infinity => self.infinity,
            FocusTarget::Working => self.working,
        }
    }
}

/// Why the lens driver failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Dw9714Error<E> {
    /// A calibrated code is above [`MAX_CODE`] (refused when the driver is made).
    CodeOutOfRange {
        /// The code.
        code: u16,
    },
    /// The slew setting does not fit in 4 bits.
    SlewOutOfRange {
        /// The setting.
        slew: u8,
    },
    /// The I²C write failed (no acknowledge, bus error).
    I2c(E),
}

impl<E: core::fmt::Debug> focus::Error for Dw9714Error<E> {
    fn kind(&self) -> ErrorKind {
        match self {
            Dw9714Error::CodeOutOfRange { .. } | Dw9714Error::SlewOutOfRange { .. } => ErrorKind::OutOfRange,
            Dw9714Error::I2c(_) => ErrorKind::Fault,
        }
    }
}

impl<E: core::fmt::Debug> core::fmt::Display for Dw9714Error<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Dw9714Error::CodeOutOfRange { code } => {
                write!(f, "lens code {code} is above the 10-bit maximum {MAX_CODE}")
            }
            Dw9714Error::SlewOutOfRange { slew } => write!(f, "slew setting {slew} does not fit in 4 bits (0..=15)"),
            Dw9714Error::I2c(e) => write!(f, "I2C write to the lens driver failed: {e:?}"),
        }
    }
}

/// The register word of a move to `code` with slew `slew` (powered up, FLAG 0).
pub const fn word(code: u16, slew: u8) -> u16 {
    ((code & MAX_CODE) << 4) | (slew as u16 & 0x0f)
}

/// The power-down word (PD = 1).
pub const POWER_DOWN: u16 = 0x8000;

/// A DW9714-style voice-coil driver with the instrument's two positions.
#[derive(Debug)]
pub struct Dw9714<I, C> {
    i2c: I,
    clock: C,
    address: u8,
    positions: Dw9714Positions,
    slew: u8,
    settle_us: u64,
    /// Code and instant of the last write.
    last: Option<(u16, Instant)>,
}

impl<I: I2c, C: Monotonic> Dw9714<I, C> {
    /// A driver at `address` with the two calibrated codes, slew setting `slew` (0..=15; 0 is the
    /// chip's direct mode) and a settle time of `settle_us` after each move. Nothing is written
    /// until the first move.
    pub fn new(
        i2c: I,
        clock: C,
        address: u8,
        positions: Dw9714Positions,
        slew: u8,
        settle_us: u64,
    ) -> Result<Self, Dw9714Error<I::Error>> {
        for code in [positions.infinity, positions.working] {
            if code > MAX_CODE {
                return Err(Dw9714Error::CodeOutOfRange { code });
            }
        }
        if slew > 0x0f {
            return Err(Dw9714Error::SlewOutOfRange { slew });
        }
        Ok(Dw9714 {
            i2c,
            clock,
            address,
            positions,
            slew,
            settle_us,
            last: None,
        })
    }

    /// Write a raw code (a calibration sweep); the move settles like a named one.
    pub fn move_to_code(&mut self, code: u16) -> Result<(), Dw9714Error<I::Error>> {
        if code > MAX_CODE {
            return Err(Dw9714Error::CodeOutOfRange { code });
        }
        // A repeated code needs no settling: the coil is already there.
        if let Some((c, _)) = self.last
            && c == code
        {
            return Ok(());
        }
        self.write(word(code, self.slew))?;
        self.last = Some((code, self.clock.now()));
        Ok(())
    }

    /// Power the output stage down (the lens returns to rest); the next move powers it up.
    pub fn power_down(&mut self) -> Result<(), Dw9714Error<I::Error>> {
        self.write(POWER_DOWN)?;
        self.last = None;
        Ok(())
    }

    /// The last code written, if any.
    pub fn code(&self) -> Option<u16> {
        self.last.map(|(c, _)| c)
    }

    /// The bus and clock back.
    pub fn release(self) -> (I, C) {
        (self.i2c, self.clock)
    }

    fn write(&mut self, w: u16) -> Result<(), Dw9714Error<I::Error>> {
        self.i2c.write(self.address, &w.to_be_bytes()).map_err(Dw9714Error::I2c)
    }
}

impl<I: I2c, C: Monotonic> focus::ErrorType for Dw9714<I, C> {
    type Error = Dw9714Error<I::Error>;
}

impl<I: I2c, C: Monotonic> FocusActuator for Dw9714<I, C> {
    fn move_to(&mut self, target: FocusTarget) -> Result<(), Self::Error> {
        self.move_to_code(self.positions.of(target))
    }

    fn is_settled(&mut self) -> Result<bool, Self::Error> {
        Ok(match self.last {
            None => true,
            Some((_, at)) => self.clock.now() >= at.add_micros(self.settle_us),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::doubles::SimClock;
    use embedded_hal::i2c::{ErrorKind as I2cKind, ErrorType, NoAcknowledgeSource, Operation};

    /// A hand-written I²C bus: records every write, optionally refuses them.
    #[derive(Debug, Default)]
    struct Bus {
        writes: Vec<(u8, Vec<u8>)>,
        nack: bool,
    }

    impl ErrorType for Bus {
        type Error = I2cKind;
    }

    impl I2c for Bus {
        fn transaction(&mut self, address: u8, ops: &mut [Operation<'_>]) -> Result<(), I2cKind> {
            if self.nack {
                return Err(I2cKind::NoAcknowledge(NoAcknowledgeSource::Address));
            }
            for op in ops {
                match op {
                    Operation::Write(b) => self.writes.push((address, b.to_vec())),
                    Operation::Read(_) => panic!("the DW9714 driver never reads"),
                }
            }
            Ok(())
        }
    }

    const POS: Dw9714Positions = Dw9714Positions {
        infinity: 0x155,
        working: 1023,
    };

    #[test]
    fn moves_write_the_code_msb_first_and_settle_after_the_settle_time() {
        let clock = SimClock::new(1_000);
        let mut d = Dw9714::new(Bus::default(), clock.clone(), DEFAULT_ADDRESS, POS, 0x3, 8_000).unwrap();
        assert_eq!(d.is_settled(), Ok(true), "nothing commanded");
        d.move_to(FocusTarget::Infinity).unwrap();
        // 0x155 << 4 | 3 = 0x1553: PD 0, FLAG 0.
        assert_eq!(d.i2c.writes, vec![(0x0C, vec![0x15, 0x53])]);
        assert_eq!(d.is_settled(), Ok(false));
        clock.advance_us(7_999);
        assert_eq!(d.is_settled(), Ok(false));
        clock.advance_us(1);
        assert_eq!(d.is_settled(), Ok(true));
        d.move_to(FocusTarget::Working).unwrap();
        // 1023 << 4 | 3 = 0x3ff3.
        assert_eq!(d.i2c.writes[1], (0x0C, vec![0x3f, 0xf3]));
        assert_eq!(d.is_settled(), Ok(false));
        // The same position again: no write, no settling.
        clock.advance_us(8_000);
        d.move_to(FocusTarget::Working).unwrap();
        assert_eq!(d.i2c.writes.len(), 2);
        assert_eq!(d.is_settled(), Ok(true));
        d.power_down().unwrap();
        assert_eq!(d.i2c.writes[2], (0x0C, vec![0x80, 0x00]));
        assert_eq!(d.code(), None);
        d.move_to_code(0).unwrap();
        assert_eq!(d.i2c.writes[3], (0x0C, vec![0x00, 0x03]));
    }

    #[test]
    fn bad_calibration_and_bus_errors_are_typed() {
        use crate::focus::Error as _;
        let clock = SimClock::new(0);
        let bad = Dw9714Positions {
            infinity: 1024,
            working: 10,
        };
        let e = Dw9714::new(Bus::default(), clock.clone(), DEFAULT_ADDRESS, bad, 0, 1).unwrap_err();
        assert_eq!(e, Dw9714Error::CodeOutOfRange { code: 1024 });
        assert_eq!(e.kind(), ErrorKind::OutOfRange);
        let e = Dw9714::new(Bus::default(), clock.clone(), DEFAULT_ADDRESS, POS, 16, 1).unwrap_err();
        assert_eq!(e, Dw9714Error::SlewOutOfRange { slew: 16 });
        let mut d = Dw9714::new(Bus::default(), clock, DEFAULT_ADDRESS, POS, 0, 1).unwrap();
        assert_eq!(d.move_to_code(2000), Err(Dw9714Error::CodeOutOfRange { code: 2000 }));
        d.i2c.nack = true;
        let e = d.move_to(FocusTarget::Infinity).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Fault);
        assert_eq!(d.code(), None, "a failed write is no move");
        assert_eq!(word(0x2aa, 0xf), 0x2aaf);
    }
}
