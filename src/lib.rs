//! # acvision — the ACVISION host tool's library
//!
//! The `acv` binary is a thin command-line layer over this library, which in turn is a thin
//! layer over `acv-core`: it reads and writes the documented JSON formats and converts units at
//! the edge (the core works in mm and rad; reports use µm and arc-seconds).
//!
//! Every command lives here, one module per command (`measure`, `spot`, `detect`, `render`,
//! `simulate`, `resect`, `compare`, `calibrate`; the small glue of `config`, `camera` and `compare` in
//! [`commands`]), so that each can be run and tested without spawning a process; `main.rs`
//! only parses the arguments and prints. [`report`] holds what the reports share: the six-DOF
//! key table, the standard-uncertainty and correlation JSON and the expanded uncertainty.

pub mod atomic;
pub mod budget;
pub mod calibrate;
pub mod calibrate_plots;
pub mod camera_files;
pub mod commands;
pub mod compare;
pub mod config;
pub mod csv_out;
pub mod detect;
pub mod devices;
pub mod limits;
pub mod measure;
pub mod record;
pub mod render;
pub mod report;
pub mod resect;
pub mod run;
pub mod simulate;
pub mod spot;
pub mod validate;
