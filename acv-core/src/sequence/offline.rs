//! The offline driver: one measurement from two frames already on file, by answering every
//! action of a [`Sequence`] at once on a virtual clock.
//!
//! It is a caller of the state machine like any other (the `Instrument` of `acv-hal` is the
//! hardware one), kept out of [`Sequence`] so that the machine only knows its protocol. Its
//! errors are its own: the sequence's failure, or no measurement at all.

use super::{Action, Ending, ErrorKind, Event, Measurement, Sequence, SequenceError, UnexpectedInput};
use crate::image::{ImageView, Pixel};
use crate::time::Instant;

/// Why [`measure_frames`] gave no measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum OfflineError {
    /// The sequence failed on the frames (no spot, no board, the resection, …).
    Failed(SequenceError),
    /// The sequence ended without a measurement: it was stopped, or (continuous mode) the
    /// photogrammetry frame has no second autocollimation frame to bracket it.
    NoMeasurement,
    /// The sequence refused an answer: it was already under way when it was handed over.
    Refused(UnexpectedInput),
}

impl OfflineError {
    /// Which part of the instrument failed ([`ErrorKind::Stopped`] when no measurement came).
    pub const fn kind(&self) -> ErrorKind {
        match self {
            OfflineError::Failed(e) => e.kind(),
            OfflineError::NoMeasurement | OfflineError::Refused(_) => ErrorKind::Stopped,
        }
    }

    /// The sequence's view of the error: the failure itself, or [`SequenceError::Stopped`] when
    /// no measurement came (what a report of the sequence's errors prints).
    pub fn sequence_error(&self) -> SequenceError {
        match self {
            OfflineError::Failed(e) => *e,
            OfflineError::NoMeasurement | OfflineError::Refused(_) => SequenceError::Stopped,
        }
    }
}

impl core::fmt::Display for OfflineError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            OfflineError::Failed(e) => write!(f, "{e}"),
            OfflineError::NoMeasurement => write!(f, "{}", SequenceError::Stopped),
            OfflineError::Refused(e) => write!(f, "the sequence was already under way ({e})"),
        }
    }
}

impl core::error::Error for OfflineError {}

/// Run a fresh single-mode sequence on two frames that were already taken with the right LED
/// and focus state (files, a recording): every LED, focus and wait action is answered at once
/// on a virtual clock starting at `start`, the first capture gets `ac`, the second `pg`, each
/// stamped at its request plus half its exposure. This is the whole of an offline measurement
/// (`acv measure --ac … --pg …`). A continuous-mode sequence is stopped after its first
/// measurement (and gives [`OfflineError::NoMeasurement`], as it needs a third frame); a
/// sequence already under way gives [`OfflineError::Refused`] or
/// [`OfflineError::NoMeasurement`].
pub fn measure_frames<P: Pixel>(
    seq: &mut Sequence<'_>,
    start: Instant,
    ac: &ImageView<'_, P>,
    pg: &ImageView<'_, P>,
) -> Result<Measurement, OfflineError> {
    let mut now = start;
    let mut captures = 0u32;
    let mut result = None;
    // Bounded: a single sequence takes 9 actions (plus retries, which never happen here).
    for _ in 0..64 {
        while let Some(ev) = seq.poll_event() {
            match ev {
                Event::Measurement(m) => {
                    result = Some(m);
                    seq.stop(now);
                }
                Event::Finished(Ending::Failed(e)) => return Err(OfflineError::Failed(e)),
                Event::Finished(_) => return result.ok_or(OfflineError::NoMeasurement),
            }
        }
        let answered = match seq.poll_action() {
            None => {
                seq.stop(now);
                Ok(())
            }
            Some(Action::Led { .. }) => seq.handle_led(now, Ok(())),
            Some(Action::WaitUntil(t)) => {
                now = now.max(t);
                seq.handle_timeout(now);
                Ok(())
            }
            Some(Action::Focus { .. }) => seq.handle_focus_settled(now),
            Some(Action::Capture { exposure, .. }) => {
                let stamp = now + exposure.half();
                now = now + exposure;
                captures += 1;
                match captures {
                    1 => seq.handle_frame(now, stamp, ac),
                    2 => seq.handle_frame(now, stamp, pg),
                    _ => {
                        seq.stop(now);
                        Ok(())
                    }
                }
            }
        };
        answered.map_err(OfflineError::Refused)?;
    }
    Err(OfflineError::NoMeasurement)
}
