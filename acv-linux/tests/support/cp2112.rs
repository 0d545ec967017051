//! A Silicon Labs CP2112 (USB HID to SMBus/GPIO bridge, 10c4:ea90) emulated on `/dev/uhid`, so
//! the kernel's own `hid-cp2112` driver binds to it and registers an 8-line gpiochip
//! (`cp2112_gpio`). The emulator answers the feature reports that driver uses for GPIO (version,
//! SMBus configuration, GPIO configuration / get / set, lock byte) after AN495, and keeps the
//! pins' electrical state, so a test can check what the LED line really did.
//!
//! The "board": line 1 is wired to line 0 (an LED monitor photodiode reads the LED), every
//! other input line is pulled high, and a line can be made stuck at a level (a broken driver).
//!
//! The SMBus side answers the driver's I²C reports (data write, read, write-read, force-send,
//! transfer status; AN495 §5–6) for one device on the bus: a DW9714-style voice-coil lens driver
//! at 0x0C that takes two-byte words (`PD · FLAG · D9..D0 · S3..S0`, MSB first) and reads back
//! the last one; every other address NACKs. Every word the lens receives is logged with its
//! `CLOCK_MONOTONIC` time, so a test sees what the kernel's driver put on the bus.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

const UHID_START: u32 = 2;
const UHID_OPEN: u32 = 4;
const UHID_CLOSE: u32 = 5;
const UHID_STOP: u32 = 3;
const UHID_OUTPUT: u32 = 6;
const UHID_GET_REPORT: u32 = 9;
const UHID_GET_REPORT_REPLY: u32 = 10;
const UHID_CREATE2: u32 = 11;
const UHID_SET_REPORT: u32 = 13;
const UHID_SET_REPORT_REPLY: u32 = 14;
/// `sizeof(struct uhid_event)` (packed: type + the largest member, `uhid_create2_req`).
const EVENT_SIZE: usize = 4 + 128 + 64 + 64 + 2 + 2 + 4 + 4 + 4 + 4 + 4096;
const BUS_USB: u16 = 3;
const EIO: u16 = 5;

const UHID_INPUT2: u32 = 12;

const DATA_READ_REQUEST: u8 = 0x10;
const DATA_WRITE_READ_REQUEST: u8 = 0x11;
const DATA_READ_FORCE_SEND: u8 = 0x12;
const DATA_READ_RESPONSE: u8 = 0x13;
const DATA_WRITE_REQUEST: u8 = 0x14;
const TRANSFER_STATUS_REQUEST: u8 = 0x15;
const TRANSFER_STATUS_RESPONSE: u8 = 0x16;
const CANCEL_TRANSFER: u8 = 0x17;
const STATUS0_COMPLETE: u8 = 0x02;
const STATUS0_ERROR: u8 = 0x03;
const STATUS1_TIMEOUT_NACK: u8 = 0x00;
/// The lens driver's 7-bit address.
pub const DW9714_ADDRESS: u8 = 0x0c;

const GPIO_CONFIG: u8 = 0x02;
const GPIO_GET: u8 = 0x03;
const GPIO_SET: u8 = 0x04;
const GET_VERSION_INFO: u8 = 0x05;
const SMBUS_CONFIG: u8 = 0x06;
const LOCK_BYTE: u8 = 0x20;

/// A vendor-defined descriptor declaring the feature reports the driver uses.
const REPORT_DESCRIPTOR: &[u8] = &[
    0x06,
    0x00,
    0xff, // Usage Page (vendor 0xff00)
    0x09,
    0x01, // Usage (1)
    0xa1,
    0x01, // Collection (Application)
    0x15,
    0x00, // Logical Minimum (0)
    0x26,
    0xff,
    0x00, // Logical Maximum (255)
    0x75,
    0x08, // Report Size (8)
    0x85,
    GPIO_CONFIG,
    0x95,
    0x04,
    0x09,
    0x01,
    0xb1,
    0x02, // Feature: 4 bytes
    0x85,
    GPIO_GET,
    0x95,
    0x01,
    0x09,
    0x01,
    0xb1,
    0x02, // Feature: 1 byte
    0x85,
    GPIO_SET,
    0x95,
    0x02,
    0x09,
    0x01,
    0xb1,
    0x02, // Feature: 2 bytes
    0x85,
    GET_VERSION_INFO,
    0x95,
    0x02,
    0x09,
    0x01,
    0xb1,
    0x02, // Feature: 2 bytes
    0x85,
    SMBUS_CONFIG,
    0x95,
    0x0d,
    0x09,
    0x01,
    0xb1,
    0x02, // Feature: 13 bytes
    0x85,
    LOCK_BYTE,
    0x95,
    0x01,
    0x09,
    0x01,
    0xb1,
    0x02, // Feature: 1 byte
    // The SMBus reports: requests out, responses in.
    0x85,
    DATA_READ_REQUEST,
    0x95,
    0x03,
    0x09,
    0x01,
    0x91,
    0x02, // Output: 3 bytes
    0x85,
    DATA_WRITE_READ_REQUEST,
    0x95,
    0x3f,
    0x09,
    0x01,
    0x91,
    0x02, // Output: 63 bytes
    0x85,
    DATA_READ_FORCE_SEND,
    0x95,
    0x02,
    0x09,
    0x01,
    0x91,
    0x02, // Output: 2 bytes
    0x85,
    DATA_READ_RESPONSE,
    0x95,
    0x3f,
    0x09,
    0x01,
    0x81,
    0x02, // Input: 63 bytes
    0x85,
    DATA_WRITE_REQUEST,
    0x95,
    0x3f,
    0x09,
    0x01,
    0x91,
    0x02, // Output: 63 bytes
    0x85,
    TRANSFER_STATUS_REQUEST,
    0x95,
    0x01,
    0x09,
    0x01,
    0x91,
    0x02, // Output: 1 byte
    0x85,
    TRANSFER_STATUS_RESPONSE,
    0x95,
    0x06,
    0x09,
    0x01,
    0x81,
    0x02, // Input: 6 bytes
    0x85,
    CANCEL_TRANSFER,
    0x95,
    0x01,
    0x09,
    0x01,
    0x91,
    0x02, // Output: 1 byte
    0xc0, // End Collection
];

/// The pins of the emulated chip.
#[derive(Debug, Default)]
pub struct Pins {
    /// Direction bits (1 = output), as configured by the driver.
    pub direction: u8,
    /// Push-pull bits.
    pub push_pull: u8,
    /// The output latch.
    pub latch: u8,
    /// Lines stuck at a level whatever the latch says: (mask, levels).
    pub stuck: (u8, u8),
    /// The electrical level of line 0 (the LED) after every change while it is an output.
    pub line0_levels: Vec<bool>,
    /// GPIO_SET reports received.
    pub sets: usize,
    /// Every level change of line 0 while it is an output: (`CLOCK_MONOTONIC` µs, level).
    pub line0_timed: Vec<(u64, bool)>,
}

/// The lens on the emulated chip's I²C bus.
#[derive(Debug, Default)]
pub struct Lens {
    /// Every word written to it: (`CLOCK_MONOTONIC` µs, word).
    pub writes: Vec<(u64, u16)>,
    /// Transfers to other addresses (NACKed).
    pub nacks: usize,
}

impl Lens {
    /// The last word received, if any.
    pub fn word(&self) -> Option<u16> {
        self.writes.last().map(|w| w.1)
    }

    /// The 10-bit code the coil is driven to, and when it was written (`None`: never written,
    /// or powered down).
    pub fn code(&self) -> Option<(u16, u64)> {
        self.writes
            .last()
            .filter(|(_, w)| w & 0x8000 == 0)
            .map(|&(t, w)| ((w >> 4) & 0x3ff, t))
    }
}

/// What the bus state machine holds between a request and the driver's status / force-send.
#[derive(Debug, Default)]
struct Bus {
    /// Status of the last transfer: complete with this many bytes, or NACK.
    status: Option<Result<u16, ()>>,
    /// Bytes of the last read, waiting for DATA_READ_FORCE_SEND.
    read: Vec<u8>,
}

impl Pins {
    /// The electrical level of every line.
    pub fn levels(&self) -> u8 {
        let driven = (self.latch & self.direction) | !self.direction; // inputs pulled high
        let mut l = (driven & !self.stuck.0) | (self.stuck.1 & self.stuck.0);
        // Line 1 reads line 0 when line 1 is an input.
        if self.direction & 0b10 == 0 {
            l = (l & !0b10) | ((l & 1) << 1);
        }
        l
    }
}

/// The emulator: one per test process (the chip stays for the whole run).
pub struct Cp2112 {
    /// Its pin state.
    pub pins: Arc<Mutex<Pins>>,
    /// The lens on its I²C bus.
    pub lens: Arc<Mutex<Lens>>,
}

fn now_us() -> u64 {
    acv_linux::clock::monotonic_us()
}

fn input(data: &[u8]) -> Vec<u8> {
    let mut ev = vec![0u8; EVENT_SIZE];
    ev[0..4].copy_from_slice(&UHID_INPUT2.to_le_bytes());
    ev[4..6].copy_from_slice(&(data.len() as u16).to_le_bytes());
    ev[6..6 + data.len()].copy_from_slice(data);
    ev
}

/// Read `len` bytes from the device at 7-bit `addr`.
fn bus_read(lens: &Lens, addr: u8, len: usize) -> Option<Vec<u8>> {
    (addr == DW9714_ADDRESS).then(|| {
        let w = lens.word().unwrap_or(0).to_be_bytes();
        (0..len).map(|i| w[i % 2]).collect()
    })
}

/// An output report of the SMBus side: the input reports that answer it.
fn smbus(report: &[u8], bus: &mut Bus, lens: &Mutex<Lens>) -> Vec<Vec<u8>> {
    let mut lens = lens.lock().unwrap();
    match report {
        [DATA_WRITE_REQUEST, addr, len, data @ ..] => {
            let (addr, len) = (addr >> 1, (*len as usize).min(data.len()));
            if addr == DW9714_ADDRESS && len == 2 {
                lens.writes.push((now_us(), u16::from_be_bytes([data[0], data[1]])));
                bus.status = Some(Ok(len as u16));
            } else {
                lens.nacks += 1;
                bus.status = Some(Err(()));
            }
            vec![]
        }
        [DATA_READ_REQUEST, addr, hi, lo, ..] | [DATA_WRITE_READ_REQUEST, addr, hi, lo, ..] => {
            let len = u16::from_be_bytes([*hi, *lo]) as usize;
            match bus_read(&lens, addr >> 1, len.min(61)) {
                Some(d) => {
                    bus.status = Some(Ok(d.len() as u16));
                    bus.read = d;
                }
                None => {
                    lens.nacks += 1;
                    bus.status = Some(Err(()));
                }
            }
            vec![]
        }
        [TRANSFER_STATUS_REQUEST, ..] => {
            let r = match bus.status {
                Some(Ok(n)) => {
                    let n = n.to_be_bytes();
                    [TRANSFER_STATUS_RESPONSE, STATUS0_COMPLETE, 0x05, 0, 0, n[0], n[1]]
                }
                _ => [
                    TRANSFER_STATUS_RESPONSE,
                    STATUS0_ERROR,
                    STATUS1_TIMEOUT_NACK,
                    0,
                    0,
                    0,
                    0,
                ],
            };
            vec![r.to_vec()]
        }
        [DATA_READ_FORCE_SEND, ..] => {
            let d = std::mem::take(&mut bus.read);
            // The full 64-byte report, as the chip sends it (the HID core checks the size).
            let mut r = vec![0u8; 64];
            r[..3].copy_from_slice(&[DATA_READ_RESPONSE, STATUS0_COMPLETE, d.len() as u8]);
            r[3..3 + d.len()].copy_from_slice(&d);
            vec![r]
        }
        [CANCEL_TRANSFER, ..] => {
            bus.status = None;
            vec![]
        }
        _ => vec![],
    }
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn create2() -> Vec<u8> {
    let mut ev = vec![0u8; EVENT_SIZE];
    ev[0..4].copy_from_slice(&UHID_CREATE2.to_le_bytes());
    let name = b"acv emulated CP2112";
    ev[4..4 + name.len()].copy_from_slice(name);
    ev[260..262].copy_from_slice(&(REPORT_DESCRIPTOR.len() as u16).to_le_bytes());
    ev[262..264].copy_from_slice(&BUS_USB.to_le_bytes());
    ev[264..268].copy_from_slice(&0x10c4u32.to_le_bytes());
    ev[268..272].copy_from_slice(&0xea90u32.to_le_bytes());
    ev[272..276].copy_from_slice(&1u32.to_le_bytes());
    ev[280..280 + REPORT_DESCRIPTOR.len()].copy_from_slice(REPORT_DESCRIPTOR);
    ev
}

fn reply(kind: u32, id: u32, err: u16, data: &[u8]) -> Vec<u8> {
    let mut ev = vec![0u8; EVENT_SIZE];
    ev[0..4].copy_from_slice(&kind.to_le_bytes());
    ev[4..8].copy_from_slice(&id.to_le_bytes());
    ev[8..10].copy_from_slice(&err.to_le_bytes());
    if kind == UHID_GET_REPORT_REPLY {
        ev[10..12].copy_from_slice(&(data.len() as u16).to_le_bytes());
        ev[12..12 + data.len()].copy_from_slice(data);
    }
    ev
}

fn serve(mut dev: File, pins: Arc<Mutex<Pins>>, lens: Arc<Mutex<Lens>>) {
    let mut ev = vec![0u8; EVENT_SIZE];
    let mut bus = Bus::default();
    loop {
        let n = match dev.read(&mut ev) {
            Ok(n) => n,
            Err(e) => panic!("cp2112 emulator: read /dev/uhid: {e}"),
        };
        if n < 4 {
            continue;
        }
        let out = match le32(&ev, 0) {
            UHID_GET_REPORT => {
                let (id, rnum) = (le32(&ev, 4), ev[8]);
                let p = pins.lock().unwrap();
                match rnum {
                    GET_VERSION_INFO => reply(UHID_GET_REPORT_REPLY, id, 0, &[rnum, 0x0c, 0x02]),
                    SMBUS_CONFIG => reply(
                        UHID_GET_REPORT_REPLY,
                        id,
                        0,
                        &[
                            rnum, 0x00, 0x01, 0x86, 0xa0, 0x02, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
                        ],
                    ),
                    GPIO_CONFIG => reply(
                        UHID_GET_REPORT_REPLY,
                        id,
                        0,
                        &[rnum, p.direction, p.push_pull, 0x00, 0x00],
                    ),
                    GPIO_GET => reply(UHID_GET_REPORT_REPLY, id, 0, &[rnum, p.levels()]),
                    LOCK_BYTE => reply(UHID_GET_REPORT_REPLY, id, 0, &[rnum, 0xff]),
                    _ => reply(UHID_GET_REPORT_REPLY, id, EIO, &[]),
                }
            }
            UHID_SET_REPORT => {
                let (id, rnum, size) = (le32(&ev, 4), ev[8], le16(&ev, 10) as usize);
                let data = &ev[12..12 + size.min(4096)];
                let mut p = pins.lock().unwrap();
                let before = p.levels() & 1 != 0;
                let err = match (rnum, data) {
                    (GPIO_CONFIG, [_, dir, pp, ..]) => {
                        p.direction = *dir;
                        p.push_pull = *pp;
                        0
                    }
                    (GPIO_SET, [_, values, mask, ..]) => {
                        p.latch = (p.latch & !mask) | (values & mask);
                        p.sets += 1;
                        0
                    }
                    (SMBUS_CONFIG, _) => 0,
                    _ => EIO,
                };
                let after = p.levels() & 1 != 0;
                if p.direction & 1 != 0 && (after != before || p.line0_levels.last() != Some(&after)) {
                    p.line0_levels.push(after);
                    p.line0_timed.push((now_us(), after));
                }
                reply(UHID_SET_REPORT_REPLY, id, err, &[])
            }
            // The SMBus side: `struct uhid_output_req` is the data, then its u16 size.
            UHID_OUTPUT => {
                let size = (le16(&ev, 4 + 4096) as usize).min(4096);
                for r in smbus(&ev[4..4 + size], &mut bus, &lens) {
                    if let Err(e) = dev.write_all(&input(&r)) {
                        panic!("cp2112 emulator: write /dev/uhid: {e}");
                    }
                }
                continue;
            }
            UHID_START | UHID_OPEN | UHID_CLOSE | UHID_STOP => continue,
            _ => continue,
        };
        if let Err(e) = dev.write_all(&out) {
            panic!("cp2112 emulator: write /dev/uhid: {e}");
        }
    }
}

/// The emulator, started on first use; waits until the kernel has registered its gpiochip.
pub fn get() -> &'static Cp2112 {
    static EMU: OnceLock<Cp2112> = OnceLock::new();
    EMU.get_or_init(|| {
        let mut dev = OpenOptions::new()
            .read(true)
            .write(true)
            .open("/dev/uhid")
            .expect("open /dev/uhid (is the uhid module loaded?)");
        dev.write_all(&create2()).expect("UHID_CREATE2");
        let pins = Arc::new(Mutex::new(Pins {
            push_pull: 0xff,
            ..Pins::default()
        }));
        let lens = Arc::new(Mutex::new(Lens::default()));
        let (p, l) = (pins.clone(), lens.clone());
        std::thread::spawn(move || serve(dev, p, l));
        let t0 = Instant::now();
        while acv_linux::led::find_chip("cp2112_gpio").is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "hid-cp2112 registered no gpiochip within 30 s"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Cp2112 { pins, lens }
    })
}
