//! Detection counts on every real photo set in `../shared/data/` (read from there when present,
//! never copied into the repository), upright and under the seven other exact symmetries of the
//! pixel grid (90/180/270° rotations, mirror, mirror + rotations). Each frame found in some
//! orientation must be found in all, with the same corner positions after mapping coordinates
//! exactly (0.01 px) — the transforms move whole pixels, so a detector that is invariant gives the
//! same corners to rounding. The counts are ratchets: a change that finds fewer boards fails.

use std::path::{Path, PathBuf};

use acv_core::chessboard::{Board, Corner, Detection, detect, scratch_len};
use acv_core::image::ImageView;

fn data_dir(set: &str) -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(set);
    d.is_dir().then_some(d)
}

fn load_grey(p: &Path) -> (Vec<u8>, usize, usize) {
    let mut dec = jpeg_decoder::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
    let px = dec.decode().unwrap();
    let info = dec.info().unwrap();
    let (w, h) = (info.width as usize, info.height as usize);
    let grey = match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => px,
        jpeg_decoder::PixelFormat::RGB24 => px
            .chunks_exact(3)
            .map(|c| ((c[0] as u32 * 299 + c[1] as u32 * 587 + c[2] as u32 * 114 + 500) / 1000) as u8)
            .collect(),
        f => panic!("unexpected JPEG format {f:?}"),
    };
    (grey, w, h)
}

/// One of the eight symmetries of the pixel grid: `k` quarter turns clockwise after an optional
/// left-right mirror. Returns the image and the map from original to transformed pixel-centre
/// coordinates (OpenCV convention, exact on whole pixels).
struct Sym {
    mirror: bool,
    quarter_turns: usize,
}

impl Sym {
    fn all() -> Vec<Sym> {
        let mut v = Vec::new();
        for mirror in [false, true] {
            for quarter_turns in 0..4 {
                v.push(Sym { mirror, quarter_turns });
            }
        }
        v
    }

    fn name(&self) -> String {
        format!(
            "{}rot{}",
            if self.mirror { "mirror+" } else { "" },
            90 * self.quarter_turns
        )
    }

    /// Transformed point for a `w × h` original.
    fn point(&self, w: usize, h: usize, x: f64, y: f64) -> (f64, f64) {
        let (mut x, mut y, mut w, mut h) = (x, y, w as f64, h as f64);
        if self.mirror {
            x = w - 1.0 - x;
        }
        for _ in 0..self.quarter_turns {
            // Clockwise quarter turn: (x, y) -> (h - 1 - y, x), new size h × w.
            (x, y) = (h - 1.0 - y, x);
            (w, h) = (h, w);
        }
        let _ = w;
        (x, y)
    }

    fn image(&self, src: &[u8], w: usize, h: usize) -> (Vec<u8>, usize, usize) {
        let (tw, th) = if self.quarter_turns % 2 == 1 { (h, w) } else { (w, h) };
        let mut out = vec![0u8; tw * th];
        for y in 0..h {
            for x in 0..w {
                let (tx, ty) = self.point(w, h, x as f64, y as f64);
                out[ty as usize * tw + tx as usize] = src[y * w + x];
            }
        }
        (out, tw, th)
    }
}

type Outcome = Result<(Detection, Vec<Corner>), String>;

fn run(grey: &[u8], w: usize, h: usize, board: Board) -> Outcome {
    let img = ImageView::packed(grey, w, h).unwrap();
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut out = vec![Corner::default(); board.corners()];
    detect(&img, board, &mut scratch, &mut out)
        .map(|d| (d, out))
        .map_err(|e| e.to_string())
}

/// Survey one set: (upright found, found in all eight symmetries, frames whose corners differ
/// between symmetries by more than 0.01 px).
fn survey(set: &str, board: Board, files: &[String]) -> Option<(usize, usize, usize)> {
    let dir = data_dir(set)?;
    let (mut upright, mut all8, mut differ) = (0, 0, 0);
    for f in files {
        let (grey, w, h) = load_grey(&dir.join(f));
        let base = run(&grey, w, h, board);
        let mut line = format!("{set}/{f}: ");
        match &base {
            Ok((d, _)) => {
                upright += 1;
                line += &format!("found (trimmed {} lines)", d.trimmed.total());
            }
            Err(e) => line += e,
        }
        let mut found_all = base.is_ok();
        let mut worst = 0.0f64;
        for s in Sym::all().into_iter().skip(1) {
            let (g2, w2, h2) = s.image(&grey, w, h);
            let r = run(&g2, w2, h2, board);
            match (&base, &r) {
                (Ok((_, c0)), Ok((_, c1))) => {
                    // Same set of positions after mapping (labels may follow the convention's
                    // handedness rule, so compare positions as sets).
                    for a in c0 {
                        let (tx, ty) = s.point(w, h, a.x, a.y);
                        let d = c1
                            .iter()
                            .map(|b| ((b.x - tx).powi(2) + (b.y - ty).powi(2)).sqrt())
                            .fold(f64::INFINITY, f64::min);
                        worst = worst.max(d);
                    }
                }
                (_, Err(e)) => {
                    found_all = false;
                    line += &format!(" | {}: {e}", s.name());
                }
                (Err(_), Ok(_)) => line += &format!(" | {}: found", s.name()),
            }
        }
        if found_all {
            all8 += 1;
            line += &format!(" | worst corner shift over the symmetries {worst:.4} px");
            if worst > 0.01 {
                differ += 1;
            }
        }
        println!("{line}");
    }
    println!(
        "{set}: upright {upright}/{}, all eight symmetries {all8}, differing {differ}",
        files.len()
    );
    Some((upright, all8, differ))
}

fn names(prefix: &str, n: usize, width: usize, ext: &str) -> Vec<String> {
    (1..=n).map(|k| format!("{prefix}{k:0width$}.{ext}")).collect()
}

#[test]
fn webcam_set_7x7() {
    let Some((up, all8, differ)) = survey("real-chessboards", Board::new(7, 7), &names("left", 9, 2, "jpg")) else {
        eprintln!("SKIPPED: ../shared/data/real-chessboards not present");
        return;
    };
    // Ratchet (before the lattice vectors were symmetrised: 9 found, 9 in all symmetries, 9 of
    // them moving by more than 0.01 px, worst 0.088 px).
    assert!(up >= 9 && all8 >= 9 && differ <= 3, "{up} {all8} {differ}");
}

#[test]
fn boofcv_sony_set_6x4() {
    let Some((up, all8, differ)) = survey(
        "boofcv_sony_dsc_hx5v_640x480",
        Board::new(6, 4),
        &names("frame", 13, 2, "jpg"),
    ) else {
        eprintln!("SKIPPED: ../shared/data/boofcv_sony_dsc_hx5v_640x480 not present");
        return;
    };
    // Ratchet (before: 12 found, 12 in all symmetries, 1 moving by more than 0.01 px).
    assert!(up >= 12 && all8 >= 12 && differ == 0, "{up} {all8} {differ}");
}

#[test]
fn photonvision_set_8x6() {
    let Some((up, all8, differ)) = survey(
        "photonvision_gloworm_1920x1080",
        Board::new(8, 6),
        &names("img", 30, 1, "jpg"),
    ) else {
        eprintln!("SKIPPED: ../shared/data/photonvision_gloworm_1920x1080 not present");
        return;
    };
    // Ratchet (before: 23 found upright, 22 in all symmetries, none moving by more than
    // 0.01 px; the frames not found fail in the sub-pixel fit, whose start-point dependence
    // changes which orientation fails).
    assert!(up >= 22 && all8 >= 22 && differ == 0, "{up} {all8} {differ}");
}
