//! Shared by the image fuzz targets: a frame (size, stride, pixel type, bit depth, region of
//! interest) described by the first bytes of the input, the rest of the input its pixels.
//!
//! Frame header, [`FRAME_HEADER`] bytes (after the target's own parameter bytes):
//!
//! | byte | meaning |
//! | --- | --- |
//! | 0–1 | width − 1, little-endian, modulo [`MAX_SIDE`] |
//! | 2–3 | height − 1, likewise; then the height is cut to at most [`MAX_PIXELS`] / width |
//! | 4 | row padding: stride = width + byte − 8 (so a stride below the width is possible) |
//! | 5 | flags: bit 0 `u16` pixels; bit 1 stride given in bytes (`from_stride_bytes`; for `u16`, bit 6 adds one byte, which the constructor must refuse); bits 2–3 fill (0 exact, 1 zero-pad, 2–3 repeat the pixel bytes); bit 4 region of interest; bit 5 mask samples to `bits` |
//! | 6 | significant bits: 0 the container's, else passed to `with_bits` |
//! | 7–14 | region of interest `x, y, width, height`, `u16` little-endian each, modulo [`MAX_SIDE`] + 1 |
//!
//! The pixels follow, one byte (`u8`) or two little-endian bytes (`u16`) each. "Exact" fill hands
//! the bytes as they are to the constructor (too few make it refuse); "zero-pad" and "repeat"
//! make a buffer of exactly the size the view needs, so arbitrary sizes (up to [`MAX_PIXELS`])
//! reach the algorithms whatever the input length.
//!
//! Every constructor's answer is checked against the documented conditions.
//!
//! With the environment variable `ACV_FUZZ_SKIP_KNOWN` set, the checks that catch the reported
//! findings (reproducers in `fuzz/regressions/`) are relaxed, so that a run can look for others
//! until those are fixed ([`check_known`]).

// Each target uses a different part of this module.
#![allow(dead_code)]

use acv_core::image::{ImageError, ImageView, Pixel, Roi};

/// Largest width and height a fuzz input can ask for, px: wide enough for the chessboard
/// detector's decimation (1 below 1600 px, up to 5 here).
pub const MAX_SIDE: usize = 4096;
/// Largest frame a fuzz input can ask for, px: keeps one run well below a second even in the
/// instrumented build (a 1024 × 1024 frame of noise takes the chessboard detector 3 s there).
pub const MAX_PIXELS: usize = 1 << 18;
/// Length of the frame header.
pub const FRAME_HEADER: usize = 15;

/// Reads fields off the front of the input; missing bytes read as zero.
pub struct Reader<'a> {
    data: &'a [u8],
}

impl<'a> Reader<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Reader { data }
    }

    pub fn u8(&mut self) -> u8 {
        match self.data.split_first() {
            Some((&b, rest)) => {
                self.data = rest;
                b
            }
            None => 0,
        }
    }

    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    pub fn rest(self) -> &'a [u8] {
        self.data
    }
}

/// How the pixel buffer is made from the input bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fill {
    /// The bytes as they are (possibly too few for the view).
    Exact,
    /// Zeros after the bytes, up to the size the view needs.
    ZeroPad,
    /// The bytes repeated up to the size the view needs.
    Repeat,
}

/// The frame the header describes.
#[derive(Clone, Copy, Debug)]
pub struct FrameSpec {
    pub width: usize,
    pub height: usize,
    /// Row stride, px (may be below the width: then the constructor must refuse).
    pub stride: usize,
    pub wide: bool,
    /// Pass the stride in bytes, plus this many extra bytes (1 makes a `u16` stride misaligned).
    pub stride_bytes: Option<usize>,
    pub fill: Fill,
    pub mask: bool,
    pub bits: u8,
    pub roi: Option<Roi>,
}

impl FrameSpec {
    pub fn parse(r: &mut Reader<'_>) -> Self {
        let width = (r.u16() as usize % MAX_SIDE) + 1;
        let height = ((r.u16() as usize % MAX_SIDE) + 1).min(MAX_PIXELS / width);
        let pad = r.u8() as usize;
        let stride = (width + pad).saturating_sub(8);
        let flags = r.u8();
        let bits = r.u8();
        let mut roi = [0usize; 4];
        for v in roi.iter_mut() {
            *v = r.u16() as usize % (MAX_SIDE + 1);
        }
        FrameSpec {
            width,
            height,
            stride,
            wide: flags & 1 != 0,
            stride_bytes: (flags & 2 != 0).then_some(((flags >> 6) & 1) as usize),
            fill: match (flags >> 2) & 3 {
                0 => Fill::Exact,
                1 => Fill::ZeroPad,
                _ => Fill::Repeat,
            },
            roi: (flags & 16 != 0).then(|| Roi::new(roi[0], roi[1], roi[2], roi[3])),
            mask: flags & 32 != 0,
            bits,
        }
    }

    /// The header bytes that parse back to this frame (used to write seeds).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(FRAME_HEADER);
        out.extend_from_slice(&((self.width - 1) as u16).to_le_bytes());
        out.extend_from_slice(&((self.height - 1) as u16).to_le_bytes());
        out.push((self.stride + 8 - self.width) as u8);
        let fill = match self.fill {
            Fill::Exact => 0,
            Fill::ZeroPad => 1,
            Fill::Repeat => 2,
        };
        let flags = self.wide as u8
            | (self.stride_bytes.is_some() as u8) << 1
            | fill << 2
            | (self.roi.is_some() as u8) << 4
            | (self.mask as u8) << 5
            | (self.stride_bytes.unwrap_or(0) as u8 & 1) << 6;
        out.push(flags);
        out.push(self.bits);
        let roi = self.roi.unwrap_or_default();
        for v in [roi.x, roi.y, roi.width, roi.height] {
            out.extend_from_slice(&(v as u16).to_le_bytes());
        }
        out
    }

    /// A packed frame of `width × height` with the given container and bits, no region.
    pub fn packed(width: usize, height: usize, wide: bool, bits: u8) -> Self {
        FrameSpec {
            width,
            height,
            stride: width,
            wide,
            stride_bytes: None,
            fill: Fill::Exact,
            mask: false,
            bits,
            roi: None,
        }
    }
}

/// `u8` and `u16` pixels from input bytes.
pub trait Sample: Pixel + core::fmt::Debug {
    const BYTES: usize;
    fn from_le(b: &[u8]) -> Self;
    fn mask(self, bits: u8) -> Self;
}

impl Sample for u8 {
    const BYTES: usize = 1;
    fn from_le(b: &[u8]) -> Self {
        b[0]
    }
    fn mask(self, bits: u8) -> Self {
        if bits == 0 || bits >= 8 {
            self
        } else {
            self & ((1u8 << bits) - 1)
        }
    }
}

impl Sample for u16 {
    const BYTES: usize = 2;
    fn from_le(b: &[u8]) -> Self {
        u16::from_le_bytes([b[0], b[1]])
    }
    fn mask(self, bits: u8) -> Self {
        if bits == 0 || bits >= 16 {
            self
        } else {
            self & ((1u16 << bits) - 1)
        }
    }
}

/// Pixels a `width × height` view with `stride` needs, or `None` on overflow.
fn needed(width: usize, height: usize, stride: usize) -> Option<usize> {
    (height - 1).checked_mul(stride)?.checked_add(width)
}

/// Fill `buf` from the pixel bytes as `spec` says.
pub fn pixels<P: Sample>(spec: &FrameSpec, bytes: &[u8], buf: &mut Vec<P>) {
    buf.clear();
    let have = bytes.chunks_exact(P::BYTES).map(P::from_le);
    let want = needed(spec.width, spec.height, spec.stride.max(spec.width)).unwrap_or(0);
    match spec.fill {
        Fill::Exact => buf.extend(have),
        Fill::ZeroPad => {
            buf.extend(have.take(want));
            buf.resize(want, P::default());
        }
        Fill::Repeat => {
            let n = bytes.len() / P::BYTES;
            if n == 0 {
                buf.resize(want, P::default());
            } else {
                buf.extend(have.cycle().take(want));
            }
        }
    }
    if spec.mask {
        let bits = spec.bits;
        buf.iter_mut().for_each(|v| *v = v.mask(bits));
    }
}

/// The view `spec` describes over `buf`, checking that every constructor accepts exactly what
/// its documentation says it accepts. `None` when the header asks for something invalid.
pub fn view<'a, P: Sample>(spec: &FrameSpec, buf: &'a [P]) -> Option<ImageView<'a, P>> {
    let (w, h, s) = (spec.width, spec.height, spec.stride);
    let fits = s >= w && needed(w, h, s).is_some_and(|n| buf.len() >= n);
    let made = match spec.stride_bytes {
        None => ImageView::new(buf, w, h, s),
        Some(extra) => {
            // The extra byte only matters for `u16`: it makes the stride misaligned.
            let stride_bytes = s * P::BYTES + extra * (P::BYTES - 1);
            let made = ImageView::from_stride_bytes(buf, w, h, stride_bytes);
            if !stride_bytes.is_multiple_of(P::BYTES) {
                assert!(
                    matches!(made, Err(ImageError::StrideNotAligned { .. })),
                    "misaligned stride accepted: {made:?}"
                );
                return None;
            }
            made
        }
    };
    let v = match made {
        Ok(v) => {
            assert!(
                fits,
                "view accepted that does not fit its buffer: {spec:?}, {} px",
                buf.len()
            );
            v
        }
        Err(e) => {
            assert!(!fits, "valid view refused: {e:?} for {spec:?}, {} px", buf.len());
            return None;
        }
    };
    assert_eq!((v.width(), v.height(), v.stride(), v.origin()), (w, h, s, (0, 0)));
    assert_eq!(v.bits(), P::BITS);
    for y in [0, h / 2, h - 1] {
        assert_eq!(v.row(y).len(), w);
    }
    assert!(v.row(h).is_empty() && v.get(w, 0).is_none() && v.get(0, h).is_none());

    let v = if spec.bits == 0 {
        v
    } else {
        match v.with_bits(spec.bits) {
            Ok(v) => {
                assert!(spec.bits <= P::BITS);
                assert_eq!(v.max_value(), (1u32 << spec.bits) - 1);
                v
            }
            Err(e) => {
                assert_eq!(e, ImageError::InvalidBitDepth);
                assert!(spec.bits > P::BITS);
                return None;
            }
        }
    };

    let Some(roi) = spec.roi else { return Some(v) };
    let fits = roi.width > 0 && roi.height > 0 && roi.x + roi.width <= v.width() && roi.y + roi.height <= v.height();
    match v.roi(roi) {
        Ok(r) => {
            assert!(fits, "region outside the view accepted: {roi:?} of {w}x{h}");
            assert_eq!(
                (r.width(), r.height(), r.origin()),
                (roi.width, roi.height, (roi.x, roi.y))
            );
            assert_eq!((r.stride(), r.bits()), (v.stride(), v.bits()));
            let last = roi.height - 1;
            assert_eq!(r.row(last), &v.row(roi.y + last)[roi.x..roi.x + roi.width]);
            assert_eq!(r.get(0, 0), v.get(roi.x, roi.y));
            Some(r)
        }
        Err(e) => {
            assert_eq!(e, ImageError::RoiOutOfBounds);
            assert!(!fits, "valid region refused: {roi:?} of {w}x{h}");
            None
        }
    }
}

/// A packed copy of a view's pixels (origin zero), for comparing a region of interest with
/// the same pixels as a frame of their own.
pub fn packed_copy<P: Pixel>(v: &ImageView<'_, P>) -> Vec<P> {
    v.rows().flat_map(|r| r.iter().copied()).collect()
}

/// Is `(x, y)` finite and on the view's pixels (full-frame coordinates, pixel centres at
/// integers, so the view covers `[ox − ½, ox + w − ½] × [oy − ½, oy + h − ½]`)?
pub fn inside<P: Pixel>(v: &ImageView<'_, P>, x: f64, y: f64) -> bool {
    inside_by(v, x, y, 0.0)
}

/// [`inside`] with the view grown by `margin` px on every side.
pub fn inside_by<P: Pixel>(v: &ImageView<'_, P>, x: f64, y: f64, margin: f64) -> bool {
    let (ox, oy) = v.origin();
    let lo = -0.5 - margin;
    let hi = -0.5 + margin;
    x.is_finite()
        && y.is_finite()
        && x >= ox as f64 + lo
        && x <= (ox + v.width()) as f64 + hi
        && y >= oy as f64 + lo
        && y <= (oy + v.height()) as f64 + hi
}

/// False when `ACV_FUZZ_SKIP_KNOWN` is set: the checks that catch the reported findings (see
/// `fuzz/regressions/`) are then off or relaxed, so that a run can look for others until those
/// are fixed.
pub fn check_known() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("ACV_FUZZ_SKIP_KNOWN").is_none())
}
