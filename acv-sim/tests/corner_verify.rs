//! Never a wrong corner in silence: the detector's verification stage on rendered boards with
//! exact truth, with a disturbance inside one square next to corner (4, 2) of a 9 × 6 board — a
//! mirror patch, a specular highlight, a dust speck, a grey occluder — and on clean renders.
//!
//! Asserted: the board is found; every returned corner lies within 3 of its reported sigma of the
//! truth in each coordinate (a flagged corner's sigma is raised to cover its error); and on clean
//! renders of several seeds the number of flagged corners is consistent with the verification's
//! nominal false-alarm rate (a binomial bound).

use acv_core::chessboard::{Board as DBoard, Corner, CornerQuality, FALSE_ALARM, detect, scratch_len};
use acv_core::image::ImageView;
use acv_sim::*;

fn scene(seed: u64) -> BoardScene {
    let cam = CameraSpec::pinhole(1024, 768, 1200.0);
    let t = 30.0f64.to_radians();
    let pose = PoseSpec {
        rotation_vector_rad: [t * 0.8, t * 0.6, 0.17],
        translation_mm: [10.0, 4.0, 700.0],
    };
    let mut sc = BoardScene::new(cam, pose, Board::new(9, 6, 30.0));
    sc.blur = Blur::Gaussian { sigma_px: 1.0 };
    sc.seed = seed;
    sc
}

/// Detect and return the corners with their errors from the truth (px, per coordinate).
fn run(sc: &BoardScene) -> (Vec<Corner>, Vec<(f64, f64)>, usize) {
    let f = render_board(sc).unwrap();
    let truth = board_truth(sc).unwrap();
    let img = ImageView::packed(&f.data, f.width as usize, f.height as usize)
        .unwrap()
        .with_bits(f.bits)
        .unwrap();
    let mut scratch = vec![0.0f32; scratch_len(f.width as usize, f.height as usize)];
    let mut out = vec![Corner::default(); 54];
    let det = detect(&img, DBoard::new(9, 6), &mut scratch, &mut out).expect("board found");
    let err = out
        .iter()
        .map(|c| {
            let t = truth
                .corners
                .iter()
                .find(|t| t.i == c.i as u32 && t.j == c.j as u32)
                .unwrap();
            (c.x - t.x, c.y - t.y)
        })
        .collect();
    (out, err, det.flagged)
}

/// A square patch of `size_mm` and `reflectance` centred `offset_mm` from corner (4, 2) along a
/// diagonal (`side` ±1 picks the square: the two have opposite colours).
fn patch(sc: &BoardScene, offset_mm: f64, size_mm: f64, reflectance: f64, side: f64) -> Patch {
    let c = sc.board.corner_mm(4, 2);
    Patch {
        centre_mm: [c[0] + side * offset_mm, c[1] + offset_mm],
        size_mm: [size_mm, size_mm],
        reflectance,
    }
}

/// Corners beyond 3 sigma in a coordinate: `touched` ones (the patch's corner and its
/// neighbours) must never be; the others are counted (an honest sigma puts 0.27 % of clean
/// coordinates there) and returned with the number of coordinates.
fn beyond_three_sigma(name: &str, corners: &[Corner], err: &[(f64, f64)], touched: bool) -> (usize, usize) {
    let mut beyond = 0;
    for (c, e) in corners.iter().zip(err) {
        let z = e.0.abs().max(e.1.abs()) / c.sigma_px;
        let near = (c.i as i64 - 4).abs() <= 1 && (c.j as i64 - 2).abs() <= 1;
        if touched && near {
            assert!(
                z <= 3.0,
                "{name}: corner ({}, {}) off by ({:.4}, {:.4}) px = {z:.1} sigma (sigma {:.4} px, {:?})",
                c.i,
                c.j,
                e.0,
                e.1,
                c.sigma_px,
                c.quality
            );
        } else {
            beyond += usize::from(e.0.abs() > 3.0 * c.sigma_px) + usize::from(e.1.abs() > 3.0 * c.sigma_px);
        }
    }
    (beyond, 2 * corners.len())
}

/// Upper bound on the clean coordinates beyond 3 sigma: Binomial(n, 0.0027) exceeds it with
/// probability below 1e-3 (Poisson tail of the mean `0.0027 n`, computed).
fn binomial_bound(n: usize) -> usize {
    let mean = 0.0027 * n as f64;
    let (mut k, mut term, mut cdf) = (0usize, (-mean).exp(), (-mean).exp());
    while 1.0 - cdf > 1e-3 {
        k += 1;
        term *= mean / k as f64;
        cdf += term;
    }
    k + 1
}

#[test]
fn a_disturbed_square_never_moves_a_corner_beyond_three_sigma() {
    let cases: [(&str, f64, f64, f64); 4] = [
        // A mirror patch (bright, 14 mm) filling most of the square, 2 mm from its edges.
        ("mirror", 9.0, 14.0, 0.95),
        // A specular highlight (saturating) close to the corner.
        ("highlight", 5.0, 4.0, 1.0),
        // A dark dust speck close to the corner.
        ("dust", 4.0, 2.5, 0.02),
        // A grey occluder over part of the corner's window.
        ("occluder", 8.0, 8.0, 0.5),
    ];
    let (mut beyond, mut coords) = (0, 0);
    for (name, offset, size, refl) in cases {
        for side in [1.0, -1.0] {
            let mut sc = scene(7);
            let p = patch(&sc, offset, size, refl, side);
            sc.occluders.push(p);
            let (corners, err, flagged) = run(&sc);
            for c in corners.iter().filter(|c| !c.quality.is_clean()) {
                println!(
                    "{name} {side}: flagged ({}, {}) {:?} sigma {:.4}",
                    c.i, c.j, c.quality, c.sigma_px
                );
            }
            let worst = corners
                .iter()
                .zip(&err)
                .map(|(c, e)| e.0.abs().max(e.1.abs()) / c.sigma_px)
                .fold(0.0, f64::max);
            println!("{name} {side}: {flagged} flagged, worst {worst:.2} sigma");
            let (b, n) = beyond_three_sigma(name, &corners, &err, true);
            beyond += b;
            coords += n;
            // Only corners whose window the patch reaches may be flagged: (4, 2) and its neighbours.
            for c in corners.iter().filter(|c| !c.quality.is_clean()) {
                assert!(
                    (c.i as i64 - 4).abs() <= 1 && (c.j as i64 - 2).abs() <= 1,
                    "{name}: corner ({}, {}) far from the patch flagged: {:?}",
                    c.i,
                    c.j,
                    c.quality
                );
            }
        }
    }
    println!("untouched corners: {beyond} of {coords} coordinates beyond 3 sigma");
    assert!(
        beyond < binomial_bound(coords),
        "{beyond} of {coords} coordinates beyond 3 sigma"
    );
}

#[test]
fn clean_renders_are_flagged_at_the_nominal_rate() {
    // 8 seeds × 54 corners × 3 tests at α = 1e-3: expected 1.3 flags; P(X ≥ 6) < 1e-3 for
    // Binomial(1296, 1e-3).
    let seeds = 8u64;
    let mut flags = 0usize;
    let (mut beyond, mut coords) = (0, 0);
    for seed in 0..seeds {
        let sc = scene(100 + seed);
        let (corners, err, flagged) = run(&sc);
        let (b, n) = beyond_three_sigma("clean", &corners, &err, false);
        beyond += b;
        coords += n;
        for c in corners.iter().filter(|c| !c.quality.is_clean()) {
            println!("seed {seed}: flagged ({}, {}) {:?}", c.i, c.j, c.quality);
        }
        assert!(corners.iter().all(|c| !c.quality.has(CornerQuality::FALLBACK)));
        flags += flagged;
    }
    let trials = seeds as f64 * 54.0 * 3.0;
    println!(
        "clean renders: {flags} flagged corners in {trials} trials (expected {:.2}); {beyond} of {coords} coordinates beyond 3 sigma",
        trials * FALSE_ALARM
    );
    assert!(flags < 6, "{flags} false alarms on clean renders");
    assert!(
        beyond < binomial_bound(coords),
        "{beyond} of {coords} coordinates beyond 3 sigma"
    );
}
