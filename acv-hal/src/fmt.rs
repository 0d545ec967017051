//! The logging shim (the embassy `fmt.rs` pattern): `trace!` and `debug!` forward to `defmt`
//! with the `defmt` feature (firmware: deferred formatting over RTT or a UART), to the `log`
//! crate with the `log` feature (a host: any `log` back-end, e.g. `env_logger`), and to nothing
//! otherwise (the arguments are still type-checked and evaluated, so a build without logging
//! compiles exactly what one with logging does, minus the output).
//!
//! The format strings use only `{:?}`, the one placeholder both back-ends accept, so every
//! argument must be `Debug` and, with `defmt`, `defmt::Format`. With both features `defmt`
//! wins. The instrument driver ([`crate::instrument`]) traces every action it performs and
//! every answer it feeds back.
#![macro_use]
#![allow(unused_macros)]

macro_rules! trace {
    ($s:literal $(, $x:expr)* $(,)?) => {
        {
            #[cfg(feature = "defmt")]
            ::defmt::trace!($s $(, $x)*);
            #[cfg(all(feature = "log", not(feature = "defmt")))]
            ::log::trace!($s $(, $x)*);
            #[cfg(not(any(feature = "log", feature = "defmt")))]
            let _ = ($( & $x ),*);
        }
    };
}

macro_rules! debug {
    ($s:literal $(, $x:expr)* $(,)?) => {
        {
            #[cfg(feature = "defmt")]
            ::defmt::debug!($s $(, $x)*);
            #[cfg(all(feature = "log", not(feature = "defmt")))]
            ::log::debug!($s $(, $x)*);
            #[cfg(not(any(feature = "log", feature = "defmt")))]
            let _ = ($( & $x ),*);
        }
    };
}
