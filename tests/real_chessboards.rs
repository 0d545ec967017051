//! The detector on real photographs: nine webcam shots of a 7×7-inner-corner board (JPEG, blur,
//! uneven light, clutter), read from `../shared/data/real-chessboards/` when it exists (their
//! licence is unknown, so they are not in the repository).

use std::path::PathBuf;

use acv_core::chessboard::{Board, Corner, detect, scratch_len};
use acv_core::image::ImageView;

fn data_dir() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real-chessboards");
    d.is_dir().then_some(d)
}

fn load_grey(p: &std::path::Path) -> (Vec<u8>, usize, usize) {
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

#[test]
fn finds_all_49_corners_in_all_nine_photographs() {
    let Some(dir) = data_dir() else {
        eprintln!("SKIPPED: ../shared/data/real-chessboards not present (the photographs are not shipped)");
        return;
    };
    let board = Board::new(7, 7);
    let mut found = 0;
    for k in 1..=9 {
        let p = dir.join(format!("left{k:02}.jpg"));
        let (grey, w, h) = load_grey(&p);
        let img = ImageView::packed(&grey, w, h).unwrap();
        let mut scratch = vec![0.0f32; scratch_len(w, h)];
        let mut out = [Corner::default(); 49];
        match detect(&img, board, &mut scratch, &mut out) {
            Ok(det) => {
                found += 1;
                println!(
                    "{}: {} corners, square {:.1} px, rms sigma {:.4} px, ambiguous {}, flagged {}",
                    p.display(),
                    det.count,
                    det.square_px,
                    det.rms_sigma_px,
                    det.ambiguous,
                    det.flagged
                );
                for c in out.iter().filter(|c| !c.quality.is_clean()) {
                    println!("  flagged ({}, {}): {:?}", c.i, c.j, c.quality);
                }
                assert_eq!(det.count, 49);
                // 7x7 is square with cols + rows even: the labelling cannot be unique.
                assert!(det.ambiguous);
                // Every (i, j) exactly once.
                let mut seen = [false; 49];
                for c in &out {
                    seen[c.j as usize * 7 + c.i as usize] = true;
                }
                assert!(seen.iter().all(|&s| s));
            }
            Err(e) => println!("{}: {e}", p.display()),
        }
    }
    assert_eq!(found, 9, "the board must be found in all nine photographs");
}
