//! Synthetic autocollimation frames for the spot tests, written independently of the crate's
//! own model code: a circular Gaussian integrated exactly over each pixel (through `erf`), on a
//! constant background, through a sensor with Poisson shot noise, Gaussian read noise,
//! rounding and clipping.
#![allow(dead_code)]

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Poisson};

/// A spot: centre (px, pixel centres at integers), integrated flux above background (DN),
/// Gaussian standard deviation (px).
#[derive(Clone, Copy, Debug)]
pub struct TrueSpot {
    pub x: f64,
    pub y: f64,
    pub flux_dn: f64,
    pub sigma: f64,
}

/// The sensor: `DN = black + gain · Poisson((mean − black) / gain) + N(0, read²)`, rounded and
/// clipped to `[0, 2^bits − 1]`. `gain == 0` means no shot noise (pure Gaussian read noise).
#[derive(Clone, Copy, Debug)]
pub struct Sensor {
    pub black_dn: f64,
    pub background_dn: f64,
    pub read_dn: f64,
    pub gain_dn_per_e: f64,
    pub bits: u8,
}

/// Fraction of a 1-D Gaussian `(c, s)` that falls in the pixel `[u - 0.5, u + 0.5)`.
pub fn frac(u: f64, c: f64, s: f64) -> f64 {
    let k = 1.0 / (s * std::f64::consts::SQRT_2);
    0.5 * (libm::erf((u + 0.5 - c) * k) - libm::erf((u - 0.5 - c) * k))
}

/// Expected (noise-free, unquantised) value of every pixel, row-major `w × h`.
pub fn mean_image(w: usize, h: usize, sensor: &Sensor, spots: &[TrueSpot]) -> Vec<f64> {
    let mut m = vec![sensor.background_dn; w * h];
    for s in spots {
        let fx: Vec<f64> = (0..w).map(|i| frac(i as f64, s.x, s.sigma)).collect();
        let fy: Vec<f64> = (0..h).map(|j| frac(j as f64, s.y, s.sigma)).collect();
        for j in 0..h {
            for i in 0..w {
                m[j * w + i] += s.flux_dn * fx[i] * fy[j];
            }
        }
    }
    m
}

/// One noisy sample of a pixel with mean `mean` DN.
pub fn sample(mean: f64, sensor: &Sensor, rng: &mut ChaCha8Rng) -> f64 {
    let mut v = if sensor.gain_dn_per_e > 0.0 {
        let e = ((mean - sensor.black_dn) / sensor.gain_dn_per_e).max(0.0);
        let n = if e > 0.0 {
            Poisson::new(e).unwrap().sample(rng)
        } else {
            0.0
        };
        sensor.black_dn + sensor.gain_dn_per_e * n
    } else {
        mean
    };
    if sensor.read_dn > 0.0 {
        v += Normal::new(0.0, sensor.read_dn).unwrap().sample(rng);
    }
    let max = ((1u32 << sensor.bits) - 1) as f64;
    v.round().clamp(0.0, max)
}

/// A noisy frame with rows `stride` pixels apart (padding filled with a value the finder must
/// never read as image: the maximum).
pub fn frame_u8(
    w: usize,
    h: usize,
    stride: usize,
    sensor: &Sensor,
    spots: &[TrueSpot],
    rng: &mut ChaCha8Rng,
) -> Vec<u8> {
    let m = mean_image(w, h, sensor, spots);
    let mut buf = vec![255u8; stride * h];
    for j in 0..h {
        for i in 0..w {
            buf[j * stride + i] = sample(m[j * w + i], sensor, rng) as u8;
        }
    }
    buf
}

/// Same for 16-bit containers.
pub fn frame_u16(
    w: usize,
    h: usize,
    stride: usize,
    sensor: &Sensor,
    spots: &[TrueSpot],
    rng: &mut ChaCha8Rng,
) -> Vec<u16> {
    let m = mean_image(w, h, sensor, spots);
    let mut buf = vec![u16::MAX; stride * h];
    for j in 0..h {
        for i in 0..w {
            buf[j * stride + i] = sample(m[j * w + i], sensor, rng) as u16;
        }
    }
    buf
}

/// A random subpixel offset in `[-0.5, 0.5)`.
pub fn jitter(rng: &mut ChaCha8Rng) -> f64 {
    rng.random::<f64>() - 0.5
}
