//! Reproducibility, the sensor model's bit depths, and the image files.

use acv_frames::{decode_pgm, decode_png, encode_pgm, encode_png, read_pgm};
use acv_sim::{
    Blur, Board, BoardScene, CameraSpec, Image, PoseSpec, Sensor, SpotScene, expose, render_board,
    render_board_electrons, render_spot,
};

fn small_scene(seed: u64) -> BoardScene {
    let mut s = BoardScene::new(
        CameraSpec::pinhole(320, 240, 1200.0),
        PoseSpec {
            rotation_vector_rad: [0.3, -0.2, 0.4],
            translation_mm: [2.0, -1.0, 700.0],
        },
        Board::new(6, 4, 12.0),
    );
    s.seed = seed;
    s
}

#[test]
fn same_seed_same_bytes_any_thread_count() {
    let s = small_scene(7);
    let a = encode_pgm(&render_board(&s).unwrap()).unwrap();
    let b = encode_pgm(&render_board(&s).unwrap()).unwrap();
    assert_eq!(a, b, "same seed, same bytes");
    let mut s2 = s.clone();
    s2.seed = 8;
    let c = encode_pgm(&render_board(&s2).unwrap()).unwrap();
    assert_ne!(a, c, "another seed, another noise");
    // Thread count must not matter.
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let d = pool.install(|| encode_pgm(&render_board(&s).unwrap()).unwrap());
        assert_eq!(a, d, "{threads} threads");
        let sp = SpotScene {
            camera: CameraSpec::pinhole(200, 160, 5000.0),
            ..SpotScene::instrument([0.002, 0.001, -1.0])
        };
        let mut sp = sp;
        sp.autocollimator.zero_px = [99.5, 79.5];
        let e = pool.install(|| render_spot(&sp).unwrap());
        let f = render_spot(&sp).unwrap();
        assert_eq!(e, f, "spot, {threads} threads");
    }
}

#[test]
fn noise_has_the_modelled_statistics() {
    // A flat field: mean and variance of the DN follow gain · (λ + read²) after the offset.
    let sensor = Sensor::typical(16);
    let lam = 2000.0;
    let img = Image {
        width: 256,
        height: 256,
        data: vec![lam; 256 * 256],
    };
    let f = expose(&sensor, &img, 42, 1).unwrap();
    let n = f.data.len() as f64;
    let mean = f.data.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = f.data.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let g = sensor.gain_dn_per_e;
    let m_expect = sensor.black_level_dn + g * lam;
    let v_expect = g * g * (lam + sensor.read_noise_e.powi(2)) + 1.0 / 12.0;
    println!("mean {mean:.3} vs {m_expect:.3}, variance {var:.2} vs {v_expect:.2}");
    assert!((mean - m_expect).abs() < 5.0 * (v_expect / n).sqrt());
    assert!((var / v_expect - 1.0).abs() < 0.03);
}

#[test]
fn bit_depths_quantise_and_clip() {
    let mut s = small_scene(1);
    s.blur = Blur::Gaussian { sigma_px: 0.6 };
    let e = render_board_electrons(&s).unwrap();
    for bits in [8u8, 10, 12, 16] {
        let mut sensor = Sensor::noiseless(bits);
        let f = expose(&sensor, &e, 1, 1).unwrap();
        assert_eq!(f.bits, bits);
        assert_eq!(f.max_value() as u32, (1u32 << bits) - 1);
        f.validate().unwrap();
        for (&dn, &el) in f.data.iter().zip(&e.data) {
            let expect = (sensor.black_level_dn + sensor.gain_dn_per_e * el.min(sensor.full_well_e)).round();
            assert_eq!(dn as f64, expect.clamp(0.0, f.max_value() as f64));
        }
        // Overexpose: everything bright clips at full well, and at 2^bits − 1 when the gain is high.
        sensor.gain_dn_per_e *= 4.0;
        let f = expose(&sensor, &e, 1, 1).unwrap();
        assert_eq!(*f.data.iter().max().unwrap(), f.max_value());
        assert!(f.data.iter().all(|&v| v <= f.max_value()));
    }
}

#[test]
fn pgm_and_png_round_trip() {
    let s = small_scene(3);
    let e = render_board_electrons(&s).unwrap();
    for bits in [8u8, 10, 12, 16] {
        let f = expose(&Sensor::typical(bits), &e, 3, 1).unwrap();
        let pgm = encode_pgm(&f).unwrap();
        let header = format!("P5\n320 240\n{}\n", (1u32 << bits) - 1);
        assert!(pgm.starts_with(header.as_bytes()));
        assert_eq!(pgm.len(), header.len() + f.data.len() * if bits <= 8 { 1 } else { 2 });
        assert_eq!(decode_pgm(&pgm).unwrap(), f, "PGM {bits} bit");
        let png = encode_png(&f).unwrap();
        assert_eq!(decode_png(&png).unwrap(), f, "PNG {bits} bit");
    }
    // Through the file system.
    let dir = std::env::temp_dir().join(format!("acv-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = expose(&Sensor::typical(12), &e, 3, 1).unwrap();
    let path = dir.join("frame.pgm");
    acv_frames::write_pgm(&path, &f).unwrap();
    assert_eq!(read_pgm(&path).unwrap(), f);
    let path = dir.join("frame.png");
    acv_frames::write_png(&path, &f).unwrap();
    assert_eq!(acv_frames::read_png(&path).unwrap(), f);
    std::fs::remove_dir_all(&dir).unwrap();
}
