//! ACVISION golden-case firmware for QEMU's `mps2-an386` (Cortex-M4F).
//!
//! Solves the golden resections of `fixtures/golden/cases.rs` with `acv-core` (f64 in software,
//! all transcendental functions from `libm`), prints every result's IEEE-754 bit patterns over
//! semihosting, checks the printed text byte for byte against `fixtures/golden/expected.txt`
//! (the host's results, see `acv-core/tests/firmware_golden.rs`), reports the stack high-water
//! mark and exits through semihosting: status 0 only when every case solved and matched.
//!
//! Lines starting with `#` are notes, not golden output. Run it with `firmware/run.sh`.
#![no_std]
#![no_main]

use core::fmt::{self, Write};

use cortex_m_rt::{STACK_PAINT_VALUE, entry};
use cortex_m_semihosting::{debug, hio};
use panic_semihosting as _;

#[allow(dead_code)]
mod golden {
    include!("../../fixtures/golden/cases.rs");
}

/// The host's golden output; the firmware must print exactly this.
const EXPECTED: &str = include_str!("../../fixtures/golden/expected.txt");

/// A line-buffered semihosting writer that also compares everything written with [`EXPECTED`].
struct CheckedOut {
    host: hio::HostStream,
    line: [u8; 256],
    len: usize,
    /// Bytes written so far (= position in `EXPECTED`).
    pos: usize,
    /// Line number (1-based) of the first byte that differs from `EXPECTED`.
    first_mismatch: Option<usize>,
    lines: usize,
}

impl CheckedOut {
    fn flush(&mut self) -> fmt::Result {
        let n = self.len;
        self.len = 0;
        self.host.write_all(&self.line[..n]).map_err(|_| fmt::Error)
    }
}

impl Write for CheckedOut {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for &b in s.as_bytes() {
            if self.first_mismatch.is_none() && EXPECTED.as_bytes().get(self.pos) != Some(&b) {
                self.first_mismatch = Some(self.lines + 1);
            }
            self.pos += 1;
            if self.len == self.line.len() {
                self.flush()?;
            }
            self.line[self.len] = b;
            self.len += 1;
            if b == b'\n' {
                self.lines += 1;
                self.flush()?;
            }
        }
        Ok(())
    }
}

// Bounds of the stack region, from cortex-m-rt's linker script: the stack grows down from
// `_stack_start` (top of RAM) towards `_stack_end` (end of .bss/.uninit).
unsafe extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// Stack used so far (bytes) and the stack region's size. cortex-m-rt's `paint-stack` feature
/// fills `[_stack_end, _stack_start)` with `STACK_PAINT_VALUE` in the reset handler, before
/// `main` runs; the lowest word that no longer holds the paint marks the deepest the stack has
/// reached. (A pushed word that happens to equal the paint at the very bottom would hide a
/// few bytes; the paint value is an unlikely data word.)
fn stack_high_water() -> (usize, usize) {
    let bottom = &raw const _stack_end as usize;
    let top = &raw const _stack_start as usize;
    let mut p = bottom;
    while p < top {
        // SAFETY: `p` is a word-aligned address inside the RAM region that the linker script
        // reserves for the stack (both bounds are 4-byte aligned, asserted by link.x), so the
        // read is in bounds and aligned. It is volatile because this memory belongs to no Rust
        // object. Single core, no interrupts: nothing writes it concurrently.
        let word = unsafe { core::ptr::read_volatile(p as *const u32) };
        if word != STACK_PAINT_VALUE {
            break;
        }
        p += 4;
    }
    (top - p, top - bottom)
}

#[entry]
fn main() -> ! {
    let Ok(host) = hio::hstdout() else { finish(false) };
    let mut out = CheckedOut {
        host,
        line: [0; 256],
        len: 0,
        pos: 0,
        first_mismatch: None,
        lines: 0,
    };
    let solved = golden::write_all(&mut out);
    let (used, size) = stack_high_water();
    let complete = out.pos == EXPECTED.len();
    let ok = solved.is_ok() && out.first_mismatch.is_none() && complete;
    let _ = out.flush();
    // Notes go straight to the host, past the comparison.
    let lines = out.lines;
    let host = &mut out.host;
    let _ = match (&solved, out.first_mismatch) {
        (Err(golden::GoldenError::Solve(e)), _) => {
            writeln!(
                host,
                "# FAIL: a golden solve failed on the firmware: {}",
                golden::error_name(e)
            )
        }
        (Err(golden::GoldenError::Build(id)), _) => writeln!(host, "# FAIL: golden case {id} could not be built"),
        (Err(golden::GoldenError::Fmt), _) => writeln!(host, "# FAIL: semihosting output failed"),
        (Ok(_), Some(line)) => writeln!(host, "# FAIL: line {line} differs from fixtures/golden/expected.txt"),
        (Ok(_), None) if !complete => writeln!(host, "# FAIL: output length differs from fixtures/golden/expected.txt"),
        (Ok(n), None) => writeln!(
            host,
            "# OK: {n} cases, {lines} lines bit-identical to fixtures/golden/expected.txt"
        ),
    };
    let _ = writeln!(host, "# stack_high_water_bytes {used} (of {size} available)");
    finish(ok)
}

/// End the run through semihosting (QEMU exits with status 0 for success, 1 otherwise).
fn finish(ok: bool) -> ! {
    debug::exit(if ok { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    // Only reached without a semihosting host that honours the exit request.
    loop {
        cortex_m::asm::wfi();
    }
}
