//! Times the chessboard detector on image files, for the side-by-side with OpenCV
//! (`tools/opencv/chessboard_speed.py`, `tools/opencv/real_sets_table.py`): each file is read
//! once (`acv_frames::read_frame`: PGM, PNG, JPEG, TIFF; colour to Rec. 601 luma), then
//! `acv_core::chessboard::detect` runs `REPS` times on the same pixels and scratch, on this one
//! thread. One JSON line per file: `file`, `width`, `height`, `bits`, `found`, `count`, `error`
//! (the refusal, or null), `ms_min`, `ms_median` (of the `REPS` runs, decoding excluded); with
//! `--corners` also `corners`: `[i, j, x, y, sigma_px]` per returned corner.
//!
//! `cargo run --release -p acv-sim --example detect_speed -- [--reps N] [--corners] COLSxROWS FILE ...`
use acv_core::chessboard::{Board as DBoard, Corner, MAX_SIDE, detect, scratch_len};
use acv_core::image::{ImageView, Pixel};
use acv_frames::read_frame;
use std::time::Instant;

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut reps = 11usize;
    if args.first().map(String::as_str) == Some("--reps") {
        reps = args.get(1).and_then(|s| s.parse().ok()).expect("--reps N");
        args.drain(..2);
    }
    let with_corners = args.first().map(String::as_str) == Some("--corners");
    if with_corners {
        args.remove(0);
    }
    let usage = "usage: detect_speed [--reps N] [--corners] COLSxROWS FILE ...";
    let board = args.first().expect(usage);
    let (c, r) = board.split_once(['x', 'X']).expect(usage);
    let board = DBoard::new(c.parse().expect("cols"), r.parse().expect("rows"));
    for path in &args[1..] {
        let f = match read_frame(path) {
            Ok(f) => f,
            Err(e) => {
                println!(
                    "{}",
                    serde_json::json!({"file": path, "found": false, "error": e.to_string()})
                );
                continue;
            }
        };
        let (res, times) = f
            .with_view(|v| time(v, board, reps), |v| time(v, board, reps))
            .expect("frame view");
        let mut t = times.clone();
        t.sort_by(f64::total_cmp);
        let (found, corners, error) = match res {
            Ok(cs) => (true, cs, None),
            Err(e) => (false, Vec::new(), Some(format!("{e:?}"))),
        };
        let mut line = serde_json::json!({
            "file": path, "width": f.width, "height": f.height, "bits": f.bits,
            "found": found, "count": corners.len(), "error": error,
            "ms_min": t[0] * 1e3, "ms_median": t[t.len() / 2] * 1e3, "reps": reps,
        });
        if with_corners {
            let cs: Vec<_> = corners
                .iter()
                .map(|c| serde_json::json!([c.i, c.j, c.x, c.y, c.sigma_px]))
                .collect();
            line["corners"] = serde_json::Value::Array(cs);
        }
        println!("{line}");
    }
}

type Outcome = Result<Vec<Corner>, acv_core::chessboard::ChessboardError>;

fn time<P: Pixel>(img: &ImageView<'_, P>, board: DBoard, reps: usize) -> (Outcome, Vec<f64>) {
    let mut scratch = vec![0.0f32; scratch_len(img.width(), img.height())];
    let n = board.cols.min(MAX_SIDE) * board.rows.min(MAX_SIDE);
    let mut out = vec![Corner::default(); n.max(1)];
    let mut res = Ok(Vec::new());
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        let r = detect(std::hint::black_box(img), board, &mut scratch, &mut out);
        times.push(t0.elapsed().as_secs_f64());
        res = r.map(|d| out[..d.count].to_vec());
    }
    (res, times)
}
