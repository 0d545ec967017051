//! Test doubles for the VM tests.
#![allow(dead_code)]
pub mod cp2112;
