//! # acv-linux — ACVISION's hardware traits on Linux
//!
//! Implements the `acv-hal` traits on V4L2 capture devices and the GPIO character device (uAPI
//! v2). Top of the layer stack: it may use `acv-hal` and `acv-core`, nothing imports it but the
//! host tool. The adapters arrive with the instrument issue.
#![forbid(unsafe_code)]

pub use acv_hal;
