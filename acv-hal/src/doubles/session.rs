//! Replay of a recorded session: every answer the hardware and the clock gave, in order.
//!
//! A recording (the host's `acv run --record`) logs each answer the instrument driver received:
//! every clock reading, every LED switch, focus move and settle query, every exposure setting
//! and every capture with its frame, timestamp and sequence number, or its error. The driver is
//! deterministic given those answers, so feeding them back in the same order makes it ask the
//! same questions and the sequence compute the same measurements bit for bit, including the
//! failed frames, the retries and the restarts after a failure.
//!
//! [`Session`] holds the answers (shared by clones); [`SessionClock`], [`SessionLed`],
//! [`SessionFocus`] and [`SessionSensor`] answer from it. Waits take no time (the clock readings
//! are the recorded ones), and a frame is read from its file only when its capture is replayed.
//! A question that does not match the next recorded answer (the replay diverged: a different
//! configuration, or a changed core) is counted in [`Session::mismatches`] and answered with an
//! error, so a diverged replay shows up instead of passing as a clean one.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::rc::Rc;

use acv_core::image::Pixel;
use acv_core::sequence::FocusTarget;
use acv_core::time::Instant;
use embedded_hal::delay::DelayNs;
use embedded_hal::digital;

use super::replay::RecordedFrame;
use crate::clock::Monotonic;
use crate::focus::{self, FocusActuator};
use crate::sensor::{self, FrameFormat, FrameInfo, ImageSensor};

/// Where a recorded frame is.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameSource {
    /// In memory.
    Frame(RecordedFrame),
    /// A PGM or PNG file, read when the capture is replayed.
    File(PathBuf),
}

/// A successful recorded capture.
#[derive(Clone, Debug, PartialEq)]
pub struct Captured {
    /// The frame (packed; its size and depth must match the recorded format).
    pub frame: FrameSource,
    /// What the sensor reported (timestamp, format, sequence number).
    pub info: FrameInfo,
}

/// One recorded answer.
#[derive(Clone, Debug, PartialEq)]
pub enum Answer {
    /// A clock reading.
    Now(Instant),
    /// The answer to an LED switch: `Ok` or the driver's failure.
    Led {
        /// The commanded state (checked against the replay's).
        on: bool,
        /// Whether the driver accepted it.
        ok: bool,
    },
    /// The answer to a focus move.
    FocusMove {
        /// The target (checked against the replay's).
        target: FocusTarget,
        /// `Err`: the actuator's error kind.
        result: Result<(), focus::ErrorKind>,
    },
    /// The answer to a settle query.
    FocusSettled(Result<bool, focus::ErrorKind>),
    /// The answer to an exposure setting.
    Exposure {
        /// The exposure asked for, µs (checked against the replay's).
        us: u32,
        /// `Err`: the sensor's error kind.
        result: Result<(), sensor::ErrorKind>,
    },
    /// The answer to a capture.
    Capture(Result<Captured, sensor::ErrorKind>),
}

#[derive(Debug, Default)]
struct State {
    answers: VecDeque<Answer>,
    mismatches: u32,
    last_now: Instant,
    frame_errors: u32,
}

/// The recorded answers of one session, shared by the replay parts.
#[derive(Clone, Debug, Default)]
pub struct Session(Rc<RefCell<State>>);

impl Session {
    /// A session replaying `answers` in order.
    pub fn new(answers: impl IntoIterator<Item = Answer>) -> Self {
        Session(Rc::new(RefCell::new(State {
            answers: answers.into_iter().collect(),
            ..State::default()
        })))
    }

    /// Answers not yet replayed.
    pub fn remaining(&self) -> usize {
        self.0.borrow().answers.len()
    }

    /// Questions that did not match the recording (0 for a faithful replay).
    pub fn mismatches(&self) -> u32 {
        self.0.borrow().mismatches
    }

    /// Recorded frames that could not be read (missing or corrupt files).
    pub fn frame_errors(&self) -> u32 {
        self.0.borrow().frame_errors
    }

    /// The clock.
    pub fn clock(&self) -> SessionClock {
        SessionClock(self.clone())
    }

    /// The LED.
    pub fn led(&self) -> SessionLed {
        SessionLed(self.clone())
    }

    /// The focus actuator.
    pub fn focus(&self) -> SessionFocus {
        SessionFocus(self.clone())
    }

    /// The sensor with the recorded `format`, delivering `P` pixels.
    pub fn sensor<P>(&self, format: FrameFormat) -> SessionSensor<P> {
        SessionSensor {
            session: self.clone(),
            format,
            _pixel: core::marker::PhantomData,
        }
    }

    /// The next answer if `pick` accepts it (it is consumed either way when it is of the asked
    /// kind); `None` counts a mismatch.
    fn next<T>(&self, pick: impl FnOnce(&Answer) -> Option<T>) -> Option<T> {
        let mut s = self.0.borrow_mut();
        let got = s.answers.front().and_then(pick);
        if got.is_some() {
            s.answers.pop_front();
        } else {
            s.mismatches += 1;
        }
        got
    }
}

/// The recorded clock readings; its delay takes no time.
#[derive(Clone, Debug)]
pub struct SessionClock(Session);

impl Monotonic for SessionClock {
    fn now(&mut self) -> Instant {
        let t = self.0.next(|a| match a {
            Answer::Now(t) => Some(*t),
            _ => None,
        });
        let mut s = self.0.0.borrow_mut();
        // Past the end or diverged: time still moves forward, so every wait ends.
        let t = t.unwrap_or_else(|| s.last_now.add_micros(1_000));
        s.last_now = t;
        t
    }
}

impl DelayNs for SessionClock {
    fn delay_ns(&mut self, _ns: u32) {}
}

/// The recorded LED answers.
#[derive(Clone, Debug)]
pub struct SessionLed(Session);

/// The LED replay's error: the recorded driver failure, or a mismatch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayLedError;

impl digital::Error for ReplayLedError {
    fn kind(&self) -> digital::ErrorKind {
        digital::ErrorKind::Other
    }
}

impl digital::ErrorType for SessionLed {
    type Error = ReplayLedError;
}

impl SessionLed {
    fn switch(&mut self, on: bool) -> Result<(), ReplayLedError> {
        match self.0.next(|a| match a {
            Answer::Led { on: o, ok } if *o == on => Some(*ok),
            _ => None,
        }) {
            Some(true) => Ok(()),
            _ => Err(ReplayLedError),
        }
    }
}

impl digital::OutputPin for SessionLed {
    fn set_low(&mut self) -> Result<(), ReplayLedError> {
        self.switch(false)
    }

    fn set_high(&mut self) -> Result<(), ReplayLedError> {
        self.switch(true)
    }
}

/// The recorded focus answers.
#[derive(Clone, Debug)]
pub struct SessionFocus(Session);

impl focus::ErrorType for SessionFocus {
    type Error = focus::ErrorKind;
}

impl FocusActuator for SessionFocus {
    fn move_to(&mut self, target: FocusTarget) -> Result<(), focus::ErrorKind> {
        self.0
            .next(|a| match a {
                Answer::FocusMove { target: t, result } if *t == target => Some(*result),
                _ => None,
            })
            .unwrap_or(Err(focus::ErrorKind::Other))
    }

    fn is_settled(&mut self) -> Result<bool, focus::ErrorKind> {
        self.0
            .next(|a| match a {
                Answer::FocusSettled(r) => Some(*r),
                _ => None,
            })
            .unwrap_or(Err(focus::ErrorKind::Other))
    }
}

/// The recorded sensor answers: exposures and captures, frames read from their files.
#[derive(Clone, Debug)]
pub struct SessionSensor<P> {
    session: Session,
    format: FrameFormat,
    _pixel: core::marker::PhantomData<P>,
}

impl<P> sensor::ErrorType for SessionSensor<P> {
    type Error = sensor::ErrorKind;
}

impl<P: Pixel + TryFrom<u16>> ImageSensor for SessionSensor<P> {
    type Pixel = P;

    fn set_format(&mut self, format: FrameFormat) -> Result<(), sensor::ErrorKind> {
        if format == self.format {
            Ok(())
        } else {
            Err(sensor::ErrorKind::Unsupported)
        }
    }

    fn format(&self) -> FrameFormat {
        self.format
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), sensor::ErrorKind> {
        self.session
            .next(|a| match a {
                Answer::Exposure { us, result } if *us == exposure_us => Some(*result),
                _ => None,
            })
            .unwrap_or(Err(sensor::ErrorKind::Other))
    }

    fn capture(&mut self, buf: &mut [P], _timeout_us: u64) -> Result<FrameInfo, sensor::ErrorKind> {
        let c = self
            .session
            .next(|a| match a {
                Answer::Capture(r) => Some(r.clone()),
                _ => None,
            })
            .unwrap_or(Err(sensor::ErrorKind::Other))?;
        let frame = match c.frame {
            FrameSource::Frame(f) => f,
            FrameSource::File(p) => match acv_frames::read_frame(&p) {
                Ok(f) => f,
                Err(_) => {
                    self.session.0.borrow_mut().frame_errors += 1;
                    return Err(sensor::ErrorKind::Other);
                }
            },
        };
        let f = c.info.format;
        if frame.width != f.width || frame.height != f.height || frame.bits != f.bits {
            self.session.0.borrow_mut().frame_errors += 1;
            return Err(sensor::ErrorKind::Unsupported);
        }
        // Back into the recorded row stride.
        let (w, h, stride) = (f.width as usize, f.height as usize, f.stride as usize);
        if buf.len() < f.buffer_len() || stride < w {
            return Err(sensor::ErrorKind::BufferTooSmall);
        }
        for y in 0..h {
            let (src, dst) = (&frame.data[y * w..(y + 1) * w], &mut buf[y * stride..y * stride + w]);
            for (d, s) in dst.iter_mut().zip(src) {
                *d = P::try_from(*s).map_err(|_| sensor::ErrorKind::Unsupported)?;
            }
        }
        Ok(c.info)
    }
}

/// A replay needs no second delay: the clock's readings are the recorded ones.
pub type SessionDelay = SessionClock;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::Error as _;
    use embedded_hal::digital::OutputPin;

    #[test]
    fn answers_replay_in_order_and_a_divergence_is_counted() {
        let fmt = FrameFormat {
            width: 2,
            height: 2,
            stride: 3,
            bits: 8,
        };
        let frame = RecordedFrame {
            width: 2,
            height: 2,
            bits: 8,
            data: vec![1, 2, 3, 4],
        };
        let info = FrameInfo {
            timestamp: Instant::from_micros(500),
            format: fmt,
            sequence: 9,
        };
        let s = Session::new([
            Answer::Now(Instant::from_micros(100)),
            Answer::Led { on: true, ok: true },
            Answer::FocusMove {
                target: FocusTarget::Infinity,
                result: Ok(()),
            },
            Answer::FocusSettled(Ok(false)),
            Answer::Exposure {
                us: 1000,
                result: Ok(()),
            },
            Answer::Capture(Ok(Captured {
                frame: FrameSource::Frame(frame),
                info,
            })),
            Answer::Capture(Err(sensor::ErrorKind::Dropped)),
            Answer::Led { on: false, ok: false },
        ]);
        let (mut clock, mut led, mut focus) = (s.clock(), s.led(), s.focus());
        let mut sensor = s.sensor::<u8>(fmt);
        assert_eq!(clock.now(), Instant::from_micros(100));
        assert_eq!(led.set_high(), Ok(()));
        assert_eq!(focus.move_to(FocusTarget::Infinity), Ok(()));
        assert_eq!(focus.is_settled(), Ok(false));
        assert_eq!(sensor.set_exposure_us(1000), Ok(()));
        let mut buf = [0u8; 5];
        assert_eq!(sensor.capture(&mut buf, 1), Ok(info));
        assert_eq!(buf, [1, 2, 0, 3, 4], "rows back at the recorded stride");
        assert_eq!(
            sensor.capture(&mut buf, 1).unwrap_err().kind(),
            sensor::ErrorKind::Dropped
        );
        assert_eq!(s.mismatches(), 0);
        // The recording says the LED was switched off (and failed); asking to switch it on
        // is a divergence.
        assert_eq!(led.set_high(), Err(ReplayLedError));
        assert_eq!(s.mismatches(), 1);
        assert_eq!(s.remaining(), 1);
        assert_eq!(led.set_low(), Err(ReplayLedError), "the recorded failure");
        assert_eq!(s.mismatches(), 1);
        // Past the end the clock still moves.
        assert_eq!(clock.now(), Instant::from_micros(1_100));
        assert_eq!(s.mismatches(), 2);
    }
}
