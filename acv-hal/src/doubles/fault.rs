//! The fault injector: wrappers that make any sensor, LED or focus actuator misbehave on cue.
//!
//! One [`FaultPlan`] (shared by clones, so a test keeps a handle and inspects it afterwards)
//! scripts the faults and records every LED command. The wrappers pass everything else through
//! to the wrapped part unchanged.
//!
//! | fault | what the wrapper does |
//! | --- | --- |
//! | [`Faults::drop_captures`] | the listed captures (0-based) fail with `Dropped` |
//! | [`Faults::timeout_from`] | from that capture on, every capture waits its whole timeout (on the [`SimClock`], if given) and fails with `Timeout` |
//! | [`Faults::sensor_fault_at`] | that capture fails with `Other` (sensor fault) |
//! | [`Faults::stale_capture`] | that capture's timestamp is moved back by `stale_by_us` (a buffered old frame) |
//! | [`LedFault::FailsToSwitch`] | every LED command fails (the driver reports it) |
//! | [`LedFault::FailsOff`] | switching off fails, switching on works |
//! | [`LedFault::StuckOff`] | commands succeed but never reach the LED (a broken LED: it stays dark) |
//! | [`FocusFault::NeverSettles`] | moves are accepted, `is_settled` stays false |
//! | [`FocusFault::MoveFails`] | every move fails (actuator fault) |
//! | [`FocusFault::StuckAt`] | moves are accepted and reported settled, but the lens stays where it is |

use std::cell::RefCell;
use std::rc::Rc;

use acv_core::sequence::FocusTarget;
use embedded_hal::digital::{self, OutputPin};

use super::SimClock;
use crate::focus::{self, FocusActuator};
use crate::sensor::{self, FrameFormat, FrameInfo, ImageSensor};

/// How the LED misbehaves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LedFault {
    /// It works.
    #[default]
    None,
    /// Every command fails.
    FailsToSwitch,
    /// Switching off fails.
    FailsOff,
    /// Commands are accepted but the LED stays dark.
    StuckOff,
}

/// How the focus actuator misbehaves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FocusFault {
    /// It works.
    #[default]
    None,
    /// Never reports settled.
    NeverSettles,
    /// Every move fails.
    MoveFails,
    /// Reports settled but the lens stays at this position (moves are not passed on; the
    /// wrapper moves the inner actuator here once, at the first command).
    StuckAt(FocusTarget),
}

/// The script of faults and the record of what the sequence commanded.
#[derive(Debug, Default)]
pub struct Faults {
    /// Captures (0-based count of capture calls) that are dropped.
    pub drop_captures: Vec<u32>,
    /// From this capture on every capture times out.
    pub timeout_from: Option<u32>,
    /// This capture fails with a sensor fault.
    pub sensor_fault_at: Option<u32>,
    /// This capture's timestamp is moved back by `stale_by_us`.
    pub stale_capture: Option<u32>,
    /// How far back a stale frame's timestamp is, µs.
    pub stale_by_us: u64,
    /// The LED fault.
    pub led: LedFault,
    /// The focus fault.
    pub focus: FocusFault,
    /// Captures so far.
    pub captures: u32,
    /// Every LED command, in order (true: on), whether it succeeded or not.
    pub led_commands: Vec<bool>,
}

/// A shared handle on [`Faults`].
#[derive(Clone, Debug, Default)]
pub struct FaultPlan(Rc<RefCell<Faults>>);

impl FaultPlan {
    /// A plan without faults.
    pub fn new() -> Self {
        Self::default()
    }

    /// Change the script.
    pub fn with(&self, f: impl FnOnce(&mut Faults)) -> &Self {
        f(&mut self.0.borrow_mut());
        self
    }

    /// Read the record.
    pub fn get<T>(&self, f: impl FnOnce(&Faults) -> T) -> T {
        f(&self.0.borrow())
    }

    /// The last LED command (`None` if there was none).
    pub fn last_led_command(&self) -> Option<bool> {
        self.0.borrow().led_commands.last().copied()
    }
}

/// An injected fault or the wrapped part's own error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultError<E> {
    /// The wrapper injected a fault of this kind.
    Injected(&'static str),
    /// The wrapped part failed by itself.
    Inner(E),
}

/// Injected sensor error with its kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorFault<E> {
    kind: sensor::ErrorKind,
    inner: Option<E>,
}

impl<E: sensor::Error> sensor::Error for SensorFault<E> {
    fn kind(&self) -> sensor::ErrorKind {
        match &self.inner {
            Some(e) => e.kind(),
            None => self.kind,
        }
    }
}

impl<E: digital::Error> digital::Error for FaultError<E> {
    fn kind(&self) -> digital::ErrorKind {
        match self {
            FaultError::Inner(e) => e.kind(),
            FaultError::Injected(_) => digital::ErrorKind::Other,
        }
    }
}

impl<E: focus::Error> focus::Error for FaultError<E> {
    fn kind(&self) -> focus::ErrorKind {
        match self {
            FaultError::Inner(e) => e.kind(),
            FaultError::Injected(_) => focus::ErrorKind::Fault,
        }
    }
}

/// A sensor with injected faults.
#[derive(Debug)]
pub struct FaultySensor<S> {
    inner: S,
    plan: FaultPlan,
    clock: Option<SimClock>,
}

impl<S> FaultySensor<S> {
    /// Wrap `inner`; a `clock` lets injected timeouts take their virtual time.
    pub fn new(inner: S, plan: FaultPlan, clock: Option<SimClock>) -> Self {
        FaultySensor { inner, plan, clock }
    }

    /// The wrapped sensor.
    pub fn into_inner(self) -> S {
        self.inner
    }
}

impl<S: ImageSensor> sensor::ErrorType for FaultySensor<S> {
    type Error = SensorFault<S::Error>;
}

impl<S: ImageSensor> ImageSensor for FaultySensor<S> {
    type Pixel = S::Pixel;

    fn set_format(&mut self, format: FrameFormat) -> Result<(), Self::Error> {
        self.inner.set_format(format).map_err(wrap)
    }

    fn format(&self) -> FrameFormat {
        self.inner.format()
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), Self::Error> {
        self.inner.set_exposure_us(exposure_us).map_err(wrap)
    }

    fn capture(&mut self, buf: &mut [Self::Pixel], timeout_us: u64) -> Result<FrameInfo, Self::Error> {
        let (drop, timeout, fault, stale, stale_by) = {
            let mut f = self.plan.0.borrow_mut();
            let k = f.captures;
            f.captures += 1;
            (
                f.drop_captures.contains(&k),
                f.timeout_from.is_some_and(|t| k >= t),
                f.sensor_fault_at == Some(k),
                f.stale_capture == Some(k),
                f.stale_by_us,
            )
        };
        if timeout {
            if let Some(c) = &self.clock {
                c.advance_us(timeout_us);
            }
            return Err(injected(sensor::ErrorKind::Timeout));
        }
        if fault {
            return Err(injected(sensor::ErrorKind::Other));
        }
        // A dropped frame still takes its capture time.
        let mut info = self.inner.capture(buf, timeout_us).map_err(wrap)?;
        if drop {
            return Err(injected(sensor::ErrorKind::Dropped));
        }
        if stale {
            info.timestamp =
                acv_core::sequence::Instant::from_micros(info.timestamp.as_micros().saturating_sub(stale_by));
        }
        Ok(info)
    }
}

fn wrap<E>(e: E) -> SensorFault<E> {
    SensorFault {
        kind: sensor::ErrorKind::Other,
        inner: Some(e),
    }
}

fn injected<E>(kind: sensor::ErrorKind) -> SensorFault<E> {
    SensorFault { kind, inner: None }
}

/// An LED with injected faults; records every command in the plan.
#[derive(Debug)]
pub struct FaultyLed<L> {
    inner: L,
    plan: FaultPlan,
}

impl<L> FaultyLed<L> {
    /// Wrap `inner`.
    pub fn new(inner: L, plan: FaultPlan) -> Self {
        FaultyLed { inner, plan }
    }

    /// The wrapped LED.
    pub fn into_inner(self) -> L {
        self.inner
    }
}

impl<L: OutputPin> digital::ErrorType for FaultyLed<L> {
    type Error = FaultError<L::Error>;
}

impl<L: OutputPin> FaultyLed<L> {
    fn switch(&mut self, on: bool) -> Result<(), FaultError<L::Error>> {
        let fault = {
            let mut f = self.plan.0.borrow_mut();
            f.led_commands.push(on);
            f.led
        };
        match fault {
            LedFault::FailsToSwitch => Err(FaultError::Injected("LED driver fault")),
            LedFault::FailsOff if !on => Err(FaultError::Injected("LED does not switch off")),
            LedFault::StuckOff => self.inner.set_low().map_err(FaultError::Inner),
            _ if on => self.inner.set_high().map_err(FaultError::Inner),
            _ => self.inner.set_low().map_err(FaultError::Inner),
        }
    }
}

impl<L: OutputPin> OutputPin for FaultyLed<L> {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.switch(false)
    }

    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.switch(true)
    }
}

/// A focus actuator with injected faults.
#[derive(Debug)]
pub struct FaultyFocus<F> {
    inner: F,
    plan: FaultPlan,
    parked: bool,
}

impl<F> FaultyFocus<F> {
    /// Wrap `inner`.
    pub fn new(inner: F, plan: FaultPlan) -> Self {
        FaultyFocus {
            inner,
            plan,
            parked: false,
        }
    }

    /// The wrapped actuator.
    pub fn into_inner(self) -> F {
        self.inner
    }
}

impl<F: FocusActuator> focus::ErrorType for FaultyFocus<F> {
    type Error = FaultError<F::Error>;
}

impl<F: FocusActuator> FocusActuator for FaultyFocus<F> {
    fn move_to(&mut self, target: FocusTarget) -> Result<(), Self::Error> {
        let fault = self.plan.0.borrow().focus;
        match fault {
            FocusFault::MoveFails => Err(FaultError::Injected("focus actuator fault")),
            FocusFault::StuckAt(at) => {
                if !self.parked {
                    self.parked = true;
                    self.inner.move_to(at).map_err(FaultError::Inner)?;
                }
                Ok(())
            }
            _ => self.inner.move_to(target).map_err(FaultError::Inner),
        }
    }

    fn is_settled(&mut self) -> Result<bool, Self::Error> {
        let fault = self.plan.0.borrow().focus;
        match fault {
            FocusFault::NeverSettles => Ok(false),
            FocusFault::StuckAt(_) => {
                // The inner actuator finishes its one move; the wrapper claims settled anyway.
                let _ = self.inner.is_settled().map_err(FaultError::Inner)?;
                Ok(true)
            }
            _ => self.inner.is_settled().map_err(FaultError::Inner),
        }
    }
}
