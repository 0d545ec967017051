//! Render the instrument's photogrammetry and autocollimation frames with their truth:
//! `cargo run --release -p acv-sim --example render_files -- OUT_DIR`.
use acv_frames::save_frame;
use acv_sim::{BoardScene, SpotScene, board_truth, render_board, render_spot, spot_truth, write_json};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| ".".into()));
    std::fs::create_dir_all(&dir)?;
    let mut board = BoardScene::instrument_5m();
    board.pose.rotation_vector_rad = [0.01, -0.02, 0.005];
    save_frame(dir.join("board.pgm"), &render_board(&board)?)?;
    write_json(dir.join("board.json"), &board_truth(&board)?)?;
    let n = board.mirror_normal_camera().expect("the default board has a mirror");
    let spot = SpotScene::instrument(n);
    save_frame(dir.join("spot.png"), &render_spot(&spot)?)?;
    write_json(dir.join("spot.json"), &spot_truth(&spot)?)?;
    println!("wrote board.pgm/json and spot.png/json to {}", dir.display());
    Ok(())
}
