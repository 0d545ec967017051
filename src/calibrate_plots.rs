//! Figures of `acv calibrate camera --plots DIR` (SVG, plotters as for `acv simulate`'s figures,
//! each file written atomically):
//!
//! - `residuals.svg`: every used corner's residual (observed − projected) as a vector over the
//!   image, magnified so the largest is a twentieth of the width (rejected corners in red);
//! - `residual_hist.svg`: the histogram of the residuals' two components, px;
//! - `coverage.svg`: where the used corners fall in the image, one colour per view (a corner of
//!   the image that no view covers is where the distortion is extrapolated);
//! - `uncertainty_map.svg`: the projection-uncertainty map at the working distance, px (1 sigma),
//!   one shaded cell per grid node.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::calibrate::CameraReport;

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // A failure would only leave the text out.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

fn save(dir: &Path, name: &str, svg: String, out: &mut Vec<PathBuf>) -> Result<(), String> {
    let p = dir.join(name);
    crate::atomic::write(&p, svg.as_bytes()).map_err(|e| format!("{}: {e}", p.display()))?;
    out.push(p);
    Ok(())
}

fn colour(k: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    C[k % C.len()]
}

/// Write the four figures into `dir` (created if missing); the files written.
pub fn write_plots(r: &CameraReport, dir: &Path) -> Result<Vec<PathBuf>, String> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let (w, h) = (r.detected.width as f64, r.detected.height as f64);
    let c = &r.calibration;
    let mut out = Vec::new();
    let size = (900u32, (900.0 * h / w).clamp(300.0, 1200.0) as u32 + 60);

    // Residual vectors.
    let max_res = c
        .residuals
        .iter()
        .flatten()
        .map(|(d, _)| d[0].hypot(d[1]))
        .fold(0.0f64, f64::max)
        .max(1e-9);
    let gain = w / 20.0 / max_res;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut ch = ChartBuilder::on(&root)
            .caption(
                format!("residuals x {gain:.0} (largest {max_res:.3} px)"),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..w, h..0.0)
            .map_err(|x| e(&x))?;
        ch.configure_mesh()
            .x_desc("u px")
            .y_desc("v px")
            .draw()
            .map_err(|x| e(&x))?;
        for (view, res) in r.detected.views.iter().zip(&c.residuals) {
            for (px, (d, used)) in view.pixels.iter().zip(res) {
                let col = if *used { BLUE } else { RED };
                ch.draw_series(std::iter::once(PathElement::new(
                    vec![(px[0], px[1]), (px[0] + d[0] * gain, px[1] + d[1] * gain)],
                    col,
                )))
                .map_err(|x| e(&x))?;
            }
        }
        root.present().map_err(|x| e(&x))?;
    }
    save(dir, "residuals.svg", svg, &mut out)?;

    // Histogram of the residual components.
    let comps: Vec<f64> = c
        .residuals
        .iter()
        .flatten()
        .filter(|(_, u)| *u)
        .flat_map(|(d, _)| [d[0], d[1]])
        .collect();
    let lim = comps.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(1e-9);
    let bins = 40usize;
    let mut counts = vec![0u32; bins];
    for v in &comps {
        let b = (((v + lim) / (2.0 * lim)) * bins as f64).floor() as usize;
        counts[b.min(bins - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut ch = ChartBuilder::on(&root)
            .caption(
                format!(
                    "residual components, {} corners, RMS {:.4} px",
                    c.corners_used, c.rms_px
                ),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(-lim..lim, 0.0..top * 1.05)
            .map_err(|x| e(&x))?;
        ch.configure_mesh()
            .x_desc("px")
            .y_desc("count")
            .draw()
            .map_err(|x| e(&x))?;
        let bw = 2.0 * lim / bins as f64;
        ch.draw_series(counts.iter().enumerate().map(|(k, n)| {
            let x0 = -lim + k as f64 * bw;
            Rectangle::new([(x0, 0.0), (x0 + bw, *n as f64)], BLUE.mix(0.6).filled())
        }))
        .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
    }
    save(dir, "residual_hist.svg", svg, &mut out)?;

    // View coverage.
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut ch = ChartBuilder::on(&root)
            .caption(
                format!("coverage: {} views", c.poses.iter().flatten().count()),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..w, h..0.0)
            .map_err(|x| e(&x))?;
        ch.configure_mesh()
            .x_desc("u px")
            .y_desc("v px")
            .draw()
            .map_err(|x| e(&x))?;
        for (k, (view, pose)) in r.detected.views.iter().zip(&c.poses).enumerate() {
            if pose.is_none() {
                continue;
            }
            let col = colour(k);
            ch.draw_series(view.pixels.iter().map(|p| Circle::new((p[0], p[1]), 2, col.filled())))
                .map_err(|x| e(&x))?;
        }
        root.present().map_err(|x| e(&x))?;
    }
    save(dir, "coverage.svg", svg, &mut out)?;

    // The projection-uncertainty map.
    let m = &r.map;
    let worst = m.worst_px.max(1e-12);
    let (dx, dy) = (w / (m.nx - 1).max(1) as f64, h / (m.ny - 1).max(1) as f64);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut ch = ChartBuilder::on(&root)
            .caption(
                format!(
                    "projection uncertainty at {:.0} mm: {:.4} px centre, {:.4} px worst (dark)",
                    m.distance_mm, m.centre_px, m.worst_px
                ),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(-dx / 2.0..w + dx / 2.0, h + dy / 2.0..-dy / 2.0)
            .map_err(|x| e(&x))?;
        ch.configure_mesh()
            .x_desc("u px")
            .y_desc("v px")
            .draw()
            .map_err(|x| e(&x))?;
        ch.draw_series(m.nodes_px.iter().zip(&m.sigma_px).map(|(p, s)| {
            let f = if s.is_finite() {
                (s / worst).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let g = (255.0 * (1.0 - f)) as u8;
            Rectangle::new(
                [(p[0] - dx / 2.0, p[1] - dy / 2.0), (p[0] + dx / 2.0, p[1] + dy / 2.0)],
                RGBColor(255, g, g).filled(),
            )
        }))
        .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
    }
    save(dir, "uncertainty_map.svg", svg, &mut out)?;
    Ok(out)
}
