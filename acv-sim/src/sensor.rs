//! The sensor model: shot noise, full well, read noise, gain, black level, quantisation.

use acv_frames::Frame;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use rayon::prelude::*;

use crate::scene::Sensor;
use crate::{Image, SimError};

/// Noise stream of photogrammetry (board) frames.
pub const STREAM_BOARD: u32 = 1;
/// Noise stream of autocollimation (spot) frames.
pub const STREAM_SPOT: u32 = 2;

/// Convert a mean electron image into a frame: noise drawn from ChaCha12 seeded with `seed`,
/// one independent stream per row (`stream · 2³² + row`), so the result is bit-identical for any
/// number of threads.
pub fn expose(sensor: &Sensor, electrons: &Image, seed: u64, stream: u32) -> Result<Frame, SimError> {
    sensor.validate()?;
    let (w, h) = (electrons.width as usize, electrons.height as usize);
    if electrons.data.len() != w * h {
        return Err(SimError::Invalid("image data length does not match its size"));
    }
    let max = sensor.max_dn() as f64;
    let noisy = sensor.shot_noise || sensor.read_noise_e > 0.0;
    let mut data = vec![0u16; w * h];
    data.par_chunks_mut(w.max(1))
        .zip(electrons.data.par_chunks(w.max(1)))
        .enumerate()
        .for_each(|(y, (out, inp))| {
            let mut rng = ChaCha12Rng::seed_from_u64(seed);
            rng.set_stream(((stream as u64) << 32) | y as u64);
            for (o, &lam) in out.iter_mut().zip(inp) {
                let lam = if lam.is_finite() { lam.max(0.0) } else { 0.0 };
                let mut e = lam;
                if noisy {
                    if sensor.shot_noise {
                        e = if lam > 0.0 && lam < 1e15 {
                            Poisson::new(lam).map(|p| p.sample(&mut rng)).unwrap_or(lam)
                        } else {
                            lam
                        };
                    }
                    e = e.min(sensor.full_well_e);
                    if sensor.read_noise_e > 0.0 {
                        let n: f64 = rng.sample(StandardNormal);
                        e += sensor.read_noise_e * n;
                    }
                } else {
                    e = e.min(sensor.full_well_e);
                }
                let dn = (sensor.black_level_dn + sensor.gain_dn_per_e * e).round();
                *o = dn.clamp(0.0, max) as u16;
            }
        });
    Ok(Frame {
        width: electrons.width,
        height: electrons.height,
        bits: sensor.bits,
        data,
    })
}
