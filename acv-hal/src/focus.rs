//! The focus actuator: the same camera looks at infinity (autocollimation) and at the artefact
//! (photogrammetry), so the lens is refocused between the two frames.
//!
//! The actuator knows its two calibrated positions; the sequence only names them
//! ([`FocusTarget`]). A move is started by [`FocusActuator::move_to`] and is complete when
//! [`FocusActuator::is_settled`] says so (a liquid lens or voice coil settles in a few ms, a
//! stepper after its last step); the sequence owns the settle deadline.

pub use acv_core::sequence::FocusTarget;

/// What went wrong, independent of the implementation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ErrorKind {
    /// The actuator reports a fault (driver, overcurrent, lost position).
    Fault,
    /// The position is outside the actuator's range (bad calibration).
    OutOfRange,
    /// Anything else.
    Other,
}

/// A focus actuator error.
pub trait Error: core::fmt::Debug {
    /// The kind of error.
    fn kind(&self) -> ErrorKind;
}

impl Error for core::convert::Infallible {
    fn kind(&self) -> ErrorKind {
        match *self {}
    }
}

impl Error for ErrorKind {
    fn kind(&self) -> ErrorKind {
        *self
    }
}

/// The error type of a focus actuator.
pub trait ErrorType {
    /// Error type.
    type Error: Error;
}

impl<T: ErrorType + ?Sized> ErrorType for &mut T {
    type Error = T::Error;
}

/// A focus actuator with the instrument's two positions.
pub trait FocusActuator: ErrorType {
    /// Start moving to `target` (returns when the move is commanded, not when it is done).
    fn move_to(&mut self, target: FocusTarget) -> Result<(), Self::Error>;

    /// True once the last commanded move has settled.
    fn is_settled(&mut self) -> Result<bool, Self::Error>;
}

impl<T: FocusActuator + ?Sized> FocusActuator for &mut T {
    #[inline]
    fn move_to(&mut self, target: FocusTarget) -> Result<(), Self::Error> {
        T::move_to(self, target)
    }

    #[inline]
    fn is_settled(&mut self) -> Result<bool, Self::Error> {
        T::is_settled(self)
    }
}
