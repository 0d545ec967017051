//! # acvision — the ACVISION host tool's library
//!
//! The `acv` binary is a thin command-line layer over this library, which in turn is a thin
//! layer over `acv-core`: it reads and writes the documented JSON formats and converts units at
//! the edge (the core works in mm and rad; reports use µm and arc-seconds).

pub mod camera_files;
pub mod compare;
pub mod config;
pub mod resect;
