//! # acv-core — the measuring heart of ACVISION
//!
//! ACVISION measures the six degrees of freedom of an artefact (a flat mirror plus a grid of
//! calibrated reference points) with one camera: an autocollimation channel gives the mirror's
//! two tilts to arc-second level, and a space resection on the reference points gives the rest.
//! Plain 6-DOF resection of a small target far away confuses tilt with lateral position; feeding
//! the measured tilts in leaves only four unknowns (Tx, Ty, Tz and the roll about the mirror
//! normal), which are then well conditioned.
//!
//! This crate is `#![no_std]`, never allocates and contains no `unsafe`, so the same code runs in
//! a host tool and as firmware on a Cortex-M class smart camera, with bit-identical results (all
//! transcendental functions come from `libm`, see [`math`]). Every function that takes outside
//! data validates it and answers with a typed error instead of panicking.
//!
//! ## Map of the crate
//! - [`conventions`]: frames, pixel centres, rotation order and units — written down once.
//! - [`math`]: the few numeric helpers the rest shares (skew matrices, `libm` wrappers).
//! - [`rotation`]: SO(3) exponential and logarithm, Euler angles for reports.
//! - [`pose`]: the rigid transform `X_c = R X_a + t` between artefact and camera.
//! - [`camera`]: OpenCV-compatible pinhole + Brown–Conrady model with analytic Jacobians.
//! - [`lm`]: a fixed-size Levenberg–Marquardt solver (const generic parameter count).
//! - [`autocollimation`]: the channel geometry: spot centre ⟷ mirror normal and tilts, exact and
//!   small-angle ([`autocollimation::Autocollimator::reading`]).
//! - [`image`]: borrowed 8/16-bit mono frames with row stride and regions of interest.
//! - [`spot`]: the autocollimation spot: detection, ML centre and its Cramér–Rao bound.
//! - [`chessboard`]: chessboard corners: detection, labelling in the pinned board frame,
//!   sub-pixel ML refinement and its Cramér–Rao bound.
//! - [`fusion`]: where the measured tilt enters the resection: tilts → [`resection::MirrorConstraint`]
//!   (boresight, characterisation ⊕ statistics, interpolation in continuous mode).
//! - [`resection`]: one entry point [`resection::resect`] for the 6-DOF, 4-DOF (the paper's
//!   method) and soft-constrained estimators.
//! - [`uncertainty`]: pose covariance in the two reporting frames, standard and expanded
//!   uncertainties, correlation matrices, the pose difference in frames A and B.
//! - [`time`]: [`time::Instant`] and [`time::Duration`] on the caller's monotonic clock.
//! - [`sequence`]: the Sans-IO measurement sequence (autocollimation + photogrammetry frames).
//! - [`relative`]: relative poses between measurements and the rigid fit to a tracker.
//! - [`consistency`]: the χ² tests of every verdict (fit, autocollimation against
//!   photogrammetry, rigid fit) and their p-values.
//!
//! Where every concept lives, across the crates, is `docs/architecture.md`.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod autocollimation;
pub mod camera;
pub mod chessboard;
pub mod consistency;
pub mod conventions;
pub mod fusion;
pub mod image;
pub mod lm;
pub mod math;
pub mod pose;
pub mod relative;
pub mod resection;
pub mod rotation;
pub mod sequence;
pub mod spot;
pub mod time;
pub mod tracking;
pub mod uncertainty;

pub use nalgebra;
