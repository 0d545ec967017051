//! A board printed to its edge (no white margin) on a uniform and on a textured background: the
//! outer squares meet the background directly, so the lattice may grow past the board; the
//! detector must return exactly the `cols × rows` inner corners, labelled as the renderer's truth,
//! and the same corners (to 0.01 px after mapping the coordinates exactly) when the frame is
//! rotated by 90/180/270° or mirrored.

use acv_core::chessboard::{Board as DBoard, Corner, Detection, TrimmedLines, detect, scratch_len};
use acv_core::image::ImageView;
use acv_sim::*;

/// 9 × 6 inner corners of 30 mm at 700 mm, tilted, printed to its edge.
fn scene(textured: bool, background: f64) -> BoardScene {
    let cam = CameraSpec::pinhole(1024, 768, 1200.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.25, -0.15, 0.12],
        translation_mm: [8.0, -5.0, 700.0],
    };
    let mut b = Board::new(9, 6, 30.0);
    b.margin_mm = 0.0;
    let mut sc = BoardScene::new(cam, pose, b);
    sc.blur = Blur::Gaussian { sigma_px: 1.0 };
    sc.sensor = Sensor::noiseless(16);
    sc.exposure_e = 0.85 * sc.sensor.full_well_e;
    sc.background = background;
    if textured {
        // Patches of 23 mm (incommensurate with the 30 mm squares) with seeded reflectances in
        // [0.1, 0.8], everywhere outside the plate: an office-like clutter of edges and corners.
        let plate = sc.board.plate_mm();
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let s = 23.0;
        for gy in -12..12 {
            for gx in -14..14 {
                let (x0, y0) = (gx as f64 * s, gy as f64 * s);
                let (x1, y1) = (x0 + s, y0 + s);
                if x1 > plate[0] && x0 < plate[1] && y1 > plate[2] && y0 < plate[3] {
                    continue;
                }
                sc.occluders.push(Patch {
                    centre_mm: [0.5 * (x0 + x1), 0.5 * (y0 + y1)],
                    size_mm: [s, s],
                    reflectance: 0.1 + 0.7 * next(),
                });
            }
        }
    }
    sc
}

fn run(data: &[u16], w: usize, h: usize, bits: u8) -> (Detection, Vec<Corner>) {
    let img = ImageView::packed(data, w, h).unwrap().with_bits(bits).unwrap();
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut out = vec![Corner::default(); 54];
    let det = detect(&img, DBoard::new(9, 6), &mut scratch, &mut out).expect("board printed to its edge is found");
    (det, out)
}

/// `k` clockwise quarter turns after an optional mirror, of the image and of a point.
fn map_point(mirror: bool, k: usize, w: usize, h: usize, x: f64, y: f64) -> (f64, f64) {
    let (mut x, mut y, mut hh) = (x, y, h as f64);
    let mut ww = w as f64;
    if mirror {
        x = ww - 1.0 - x;
    }
    for _ in 0..k {
        (x, y) = (hh - 1.0 - y, x);
        (ww, hh) = (hh, ww);
    }
    (x, y)
}

fn transform(data: &[u16], w: usize, h: usize, mirror: bool, k: usize) -> (Vec<u16>, usize, usize) {
    let (tw, th) = if k % 2 == 1 { (h, w) } else { (w, h) };
    let mut out = vec![0u16; tw * th];
    for y in 0..h {
        for x in 0..w {
            let (tx, ty) = map_point(mirror, k, w, h, x as f64, y as f64);
            out[ty as usize * tw + tx as usize] = data[y * w + x];
        }
    }
    (out, tw, th)
}

fn check(textured: bool, background: f64) -> usize {
    let sc = scene(textured, background);
    let f = render_board(&sc).unwrap();
    let t = board_truth(&sc).unwrap();
    let (w, h) = (f.width as usize, f.height as usize);
    let (det, out) = run(&f.data, w, h, f.bits);
    println!(
        "textured {textured}, background {background}: trimmed {:?}, square {:.1} px",
        det.trimmed, det.square_px
    );
    assert_eq!(det.count, 54);
    assert!(!det.ambiguous, "9 x 6 is uniquely identifiable");
    // Noiseless, blur 1 px: the fit is within a few thousandths of the truth (the systematic
    // bound of corner_accuracy.rs is 0.003 px; 0.02 px leaves room for the steeper edge light).
    let mut worst = 0.0f64;
    for c in &out {
        let tr = t
            .corners
            .iter()
            .find(|q| q.i == c.i as u32 && q.j == c.j as u32)
            .expect("label on the board");
        worst = worst.max(((c.x - tr.x).powi(2) + (c.y - tr.y).powi(2)).sqrt());
    }
    println!("textured {textured}: worst corner error {worst:.4} px");
    assert!(worst < 0.02, "worst corner error {worst} px");
    for mirror in [false, true] {
        for k in 0..4 {
            if !mirror && k == 0 {
                continue;
            }
            let (d2, w2, h2) = transform(&f.data, w, h, mirror, k);
            let (det2, out2) = run(&d2, w2, h2, f.bits);
            assert_eq!(det2.trimmed.total(), det.trimmed.total());
            let mut worst = 0.0f64;
            for c in &out {
                let (tx, ty) = map_point(mirror, k, w, h, c.x, c.y);
                // Rotations keep the handedness, so the pinned labelling is the same corner;
                // a mirror reverses it and the labels follow identify.rs's rule instead.
                let m = if mirror {
                    out2.iter()
                        .min_by(|a, b| {
                            let da = (a.x - tx).powi(2) + (a.y - ty).powi(2);
                            let db = (b.x - tx).powi(2) + (b.y - ty).powi(2);
                            da.total_cmp(&db)
                        })
                        .unwrap()
                } else {
                    out2.iter().find(|q| q.i == c.i && q.j == c.j).unwrap()
                };
                worst = worst.max(((m.x - tx).powi(2) + (m.y - ty).powi(2)).sqrt());
            }
            println!(
                "textured {textured}, mirror {mirror}, {}°: worst shift {worst:.5} px",
                90 * k
            );
            assert!(worst < 0.01, "mirror {mirror} rot {k}: {worst} px");
        }
    }
    det.trimmed.total()
}

#[test]
fn board_printed_to_its_edge_on_uniform_background() {
    // Black, grey and white backgrounds: the outer squares of one colour merge with it.
    let trimmed: Vec<usize> = [0.05, 0.45, 0.9].iter().map(|&b| check(false, b)).collect();
    println!("lines trimmed per background: {trimmed:?}");
}

#[test]
fn board_printed_to_its_edge_on_textured_background() {
    let _ = check(true, 0.45);
}

/// The board printed to its edge beside a column of faded stripes that continue its rows (light
/// beside a black outer square, dark beside a white one, at about a third of the board's
/// contrast), on the textured background, with the typical 12-bit sensor's noise: the junctions
/// between the outer squares and the stripes alternate enough for the lattice to grow one line
/// into the stripes, and the detector must trim exactly that line (`minus_i = 1`: the stripes lie
/// beyond column `i = 0` in the board frame), label every corner as the truth, and return each
/// within 3 of its reported standard uncertainty of the truth.
#[test]
fn board_printed_to_its_edge_beside_stripes_keeps_its_own_window() {
    let mut sc = scene(true, 0.45);
    sc.sensor = Sensor::typical(12);
    sc.exposure_e = 0.85 * sc.sensor.full_well_e;
    sc.seed = 10;
    let plate = sc.board.plate_mm();
    let s = sc.board.square_mm;
    // Remove the texture patches where the stripes go, then add the stripes.
    let (x0, x1) = (plate[0] - 2.0 * s, plate[0]);
    sc.occluders
        .retain(|p| p.centre_mm[0] + 0.5 * p.size_mm[0] <= x0 - 1.0 || p.centre_mm[0] - 0.5 * p.size_mm[0] >= x1);
    for q in 0..(sc.board.rows + 1) {
        let y = plate[2] + (q as f64 + 0.5) * s;
        sc.occluders.push(Patch {
            centre_mm: [0.5 * (x0 + x1), y],
            size_mm: [x1 - x0, s],
            reflectance: if q % 2 == 0 { 0.6 } else { 0.35 },
        });
    }
    let f = render_board(&sc).unwrap();
    let t = board_truth(&sc).unwrap();
    let (w, h) = (f.width as usize, f.height as usize);
    let (det, out) = run(&f.data, w, h, f.bits);
    println!(
        "stripes: trimmed {:?}, rms sigma {:.4} px",
        det.trimmed, det.rms_sigma_px
    );
    assert_eq!(det.count, 54);
    assert_eq!(
        det.trimmed,
        TrimmedLines {
            minus_i: 1,
            ..TrimmedLines::default()
        }
    );
    let mut worst = 0.0f64;
    for c in &out {
        let tr = t
            .corners
            .iter()
            .find(|q| q.i == c.i as u32 && q.j == c.j as u32)
            .expect("label on the board");
        let d = ((c.x - tr.x).powi(2) + (c.y - tr.y).powi(2)).sqrt();
        // `sigma_px` is per coordinate: the distance's scale is sqrt(2) sigma, and 3 of those
        // is exceeded by chance with probability exp(-9) = 1.2e-4 per corner.
        let bound = 3.0 * std::f64::consts::SQRT_2 * c.sigma_px;
        worst = worst.max(d / (std::f64::consts::SQRT_2 * c.sigma_px));
        assert!(
            d <= bound,
            "corner ({}, {}) {d:.4} px from the truth, sigma {:.4}",
            c.i,
            c.j,
            c.sigma_px
        );
    }
    println!("stripes: worst corner error {worst:.2} sigma");
}
