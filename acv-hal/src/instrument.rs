//! The blocking instrument driver: the core's Sans-IO [`Sequence`] run over the hardware traits.
//!
//! The driver adds no logic of its own: it asks the sequence for its next action, performs it
//! on the hardware, and reports the result back with the current time, until the sequence
//! reports its ending (tracing each action and answer through the logging shim, `fmt.rs`).
//! Deadlines, retries, the LED-off at every ending and all failure
//! classification are the sequence's.

use core::ops::ControlFlow;

use acv_core::image::ImageView;
use acv_core::sequence::{
    Action, CaptureFailure, Ending, Event, Instant, LedFailure, Measurement, Sequence, SequenceError,
};
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::OutputPin;

use crate::clock::Monotonic;
use crate::focus::{self, FocusActuator};
use crate::sensor::{self, ImageSensor};

/// How often the focus actuator is asked whether it has settled, µs (by default).
pub const DEFAULT_SETTLE_POLL_US: u32 = 500;

/// The instrument: sensor, LED, focus actuator, clock and delay.
#[derive(Debug)]
pub struct Instrument<S, L, F, C, D> {
    /// The image sensor.
    pub sensor: S,
    /// The in-line LED (high = lit).
    pub led: L,
    /// The focus actuator.
    pub focus: F,
    /// The monotonic clock.
    pub clock: C,
    /// The delay used for waits.
    pub delay: D,
    /// Interval between settle queries of the focus actuator, µs.
    pub settle_poll_us: u32,
}

impl<S, L, F, C, D> Instrument<S, L, F, C, D>
where
    S: ImageSensor,
    L: OutputPin,
    F: FocusActuator,
    C: Monotonic,
    D: DelayNs,
{
    /// An instrument over the given parts.
    pub fn new(sensor: S, led: L, focus: F, clock: C, delay: D) -> Self {
        Instrument {
            sensor,
            led,
            focus,
            clock,
            delay,
            settle_poll_us: DEFAULT_SETTLE_POLL_US,
        }
    }

    /// The parts back.
    pub fn release(self) -> (S, L, F, C, D) {
        (self.sensor, self.led, self.focus, self.clock, self.delay)
    }

    /// Run a single-mode sequence to its end: the measurement, or why there is none.
    /// `frame` must hold the sensor format's [`buffer_len`](sensor::FrameFormat::buffer_len)
    /// pixels.
    pub fn measure(&mut self, seq: &mut Sequence<'_>, frame: &mut [S::Pixel]) -> Result<Measurement, SequenceError> {
        let mut out = None;
        let ending = self.run(seq, frame, |m| {
            out = Some(*m);
            ControlFlow::Continue(())
        });
        match (ending, out) {
            (Ending::Failed(e), _) => Err(e),
            (_, Some(m)) => Ok(m),
            // Stopped (by the caller, before this call) without a measurement.
            (_, None) => Err(SequenceError::Stopped),
        }
    }

    /// Run `seq` to its end, handing every measurement to `on_measurement`; returning
    /// `ControlFlow::Break` stops the sequence (continuous mode). Returns the ending; the LED
    /// has been commanded off.
    pub fn run(
        &mut self,
        seq: &mut Sequence<'_>,
        frame: &mut [S::Pixel],
        mut on_measurement: impl FnMut(&Measurement) -> ControlFlow<()>,
    ) -> Ending {
        self.run_with_sequence(seq, frame, |m, _| on_measurement(m))
    }

    /// [`Instrument::run`], with the sequence handed to `on_measurement` beside each
    /// measurement: its corners and screening ([`Sequence::corners`],
    /// [`Sequence::corner_status`]) are those of that measurement during the call.
    pub fn run_with_sequence(
        &mut self,
        seq: &mut Sequence<'_>,
        frame: &mut [S::Pixel],
        mut on_measurement: impl FnMut(&Measurement, &Sequence<'_>) -> ControlFlow<()>,
    ) -> Ending {
        loop {
            while let Some(ev) = seq.poll_event() {
                match ev {
                    Event::Measurement(m) => {
                        debug!("measurement {:?} at {:?}", m.index, m.pg_time);
                        if on_measurement(&m, seq).is_break() {
                            seq.stop(self.clock.now());
                        }
                    }
                    Event::Finished(e) => {
                        debug!("finished: {:?}", e);
                        return e;
                    }
                }
            }
            match seq.poll_action() {
                Some(a) => self.perform(seq, a, frame),
                None => match seq.poll_timeout() {
                    Some(t) => {
                        self.sleep_until(t);
                        seq.handle_timeout(self.clock.now());
                    }
                    // Nothing to do and nothing timed: only a finished sequence is in this
                    // state; make sure it ends rather than spin.
                    None => seq.stop(self.clock.now()),
                },
            }
        }
    }

    fn sleep_until(&mut self, t: Instant) {
        loop {
            let now = self.clock.now();
            if now >= t {
                return;
            }
            let us = t.micros_since(now).min(u32::MAX as u64) as u32;
            self.delay.delay_us(us);
        }
    }

    fn perform(&mut self, seq: &mut Sequence<'_>, action: Action, frame: &mut [S::Pixel]) {
        // The driver answers every action exactly once, so `UnexpectedInput` cannot occur.
        trace!("action {:?}", action);
        match action {
            Action::Led { on } => {
                let r = if on { self.led.set_high() } else { self.led.set_low() };
                trace!("led on={:?}: ok={:?}", on, r.is_ok());
                let _ = seq.handle_led(self.clock.now(), r.map_err(|_| LedFailure));
            }
            Action::WaitUntil(t) => {
                self.sleep_until(t);
                seq.handle_timeout(self.clock.now());
            }
            Action::Focus { target, settle_by } => {
                if let Err(e) = self.focus.move_to(target) {
                    trace!("focus move failed: {:?}", focus::Error::kind(&e));
                    let _ = seq.handle_focus_error(self.clock.now());
                    return;
                }
                loop {
                    match self.focus.is_settled() {
                        Err(e) => {
                            trace!("focus failed: {:?}", focus::Error::kind(&e));
                            let _ = seq.handle_focus_error(self.clock.now());
                            return;
                        }
                        Ok(true) => {
                            trace!("focus settled at {:?}", target);
                            let _ = seq.handle_focus_settled(self.clock.now());
                            return;
                        }
                        Ok(false) => {
                            let now = self.clock.now();
                            if now >= settle_by {
                                trace!("focus not settled by {:?}", settle_by);
                                seq.handle_timeout(now);
                                return;
                            }
                            let wait = settle_by.micros_since(now).min(self.settle_poll_us.max(1) as u64);
                            self.delay.delay_us(wait as u32);
                        }
                    }
                }
            }
            Action::Capture { exposure, deadline, .. } => {
                // The sequence checks that its exposures fit in `u32` µs.
                let exposure_us = u32::try_from(exposure.as_micros()).unwrap_or(u32::MAX);
                if let Err(e) = self.sensor.set_exposure_us(exposure_us) {
                    trace!("exposure {:?} us refused: {:?}", exposure_us, sensor::Error::kind(&e));
                    let _ = seq.handle_capture_error(self.clock.now(), failure(&e));
                    return;
                }
                let timeout_us = deadline.micros_since(self.clock.now());
                match self.sensor.capture(frame, timeout_us) {
                    Err(e) => {
                        trace!("capture failed: {:?}", sensor::Error::kind(&e));
                        let _ = seq.handle_capture_error(self.clock.now(), failure(&e));
                    }
                    Ok(info) => {
                        trace!("frame {:?}", info);
                        let f = info.format;
                        let view = ImageView::new(frame, f.width as usize, f.height as usize, f.stride as usize)
                            .and_then(|v| v.with_bits(f.bits));
                        match view {
                            Ok(v) => {
                                let _ = seq.handle_frame(self.clock.now(), info.timestamp, &v);
                            }
                            // The sensor reported a format its buffer does not hold.
                            Err(_) => {
                                let _ = seq.handle_capture_error(self.clock.now(), CaptureFailure::Fault);
                            }
                        }
                    }
                }
            }
        }
    }
}

fn failure<E: sensor::Error>(e: &E) -> CaptureFailure {
    match e.kind() {
        sensor::ErrorKind::Timeout => CaptureFailure::Timeout,
        sensor::ErrorKind::Dropped => CaptureFailure::Dropped,
        _ => CaptureFailure::Fault,
    }
}
