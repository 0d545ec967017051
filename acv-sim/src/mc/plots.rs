//! Figures as SVG and PNG (plotters). The text is drawn with DejaVu Sans, shipped in
//! `assets/fonts/` (with its licence) and compiled into the binary, so no system font or
//! fontconfig is needed.
//!
//! - `u_k2.{svg,png}`: U (k = 2) per DOF for the three solvers, log scale, frames A and B (the
//!   paper's Figure 9).
//! - `correlation_6dof.{svg,png}`: the 6-DOF correlation matrices in both frames (Figure 8).
//! - `hist_{solver}_{a|b}.{svg,png}`: histograms of each DOF with the GUM normal density.
//! - `sweep_{parameter}.{svg,png}`: U(6-DOF) / U(4-DOF) per DOF against the swept parameter.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::McError;
use super::report::Report;
use super::sweep::Sweep;
use super::trial::output_index;
use acv_core::resection::Mode;

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are a valid TrueType file (checked by the tests); a failure would only leave
        // the text out, so it is not fatal here.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

const DOF_LABELS: [&str; 6] = ["Tx", "Ty", "Tz", "Rx", "Ry", "Rz"];
const SOLVER_COLOURS: [RGBColor; 3] = [RGBColor(200, 60, 40), RGBColor(40, 90, 200), RGBColor(60, 160, 80)];
const DOF_COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn perr<E: std::fmt::Display>(e: E) -> McError {
    McError::Plot(e.to_string())
}

macro_rules! save_both {
    ($written:ident, $dir:expr, $name:expr, $size:expr, $draw:ident $(, $arg:expr)*) => {{
        let svg: PathBuf = $dir.join(format!("{}.svg", $name));
        let png: PathBuf = $dir.join(format!("{}.png", $name));
        {
            let root = SVGBackend::new(&svg, $size).into_drawing_area();
            root.fill(&WHITE).map_err(perr)?;
            $draw(&root $(, $arg)*)?;
            root.present().map_err(perr)?;
        }
        {
            let root = BitMapBackend::new(&png, $size).into_drawing_area();
            root.fill(&WHITE).map_err(perr)?;
            $draw(&root $(, $arg)*)?;
            root.present().map_err(perr)?;
        }
        $written.push(svg);
        $written.push(png);
    }};
}

/// Write every figure of a report into `dir` (created if missing); returns the files.
pub fn plot_report(rep: &Report, dir: &Path) -> Result<Vec<PathBuf>, McError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| McError::Io(format!("cannot create {}: {e}", dir.display())))?;
    let mut written = Vec::new();
    save_both!(written, dir, "u_k2", (1400, 560), draw_u_k2, rep);
    save_both!(written, dir, "correlation_6dof", (1200, 580), draw_corr, rep);
    for (s, solver) in Mode::ALL.iter().enumerate() {
        for (f, fk) in ["a", "b"].iter().enumerate() {
            save_both!(
                written,
                dir,
                format!("hist_{}_{fk}", solver.name()),
                (1350, 760),
                draw_hist,
                rep,
                s,
                f
            );
        }
    }
    Ok(written)
}

/// Write the sweep figure into `dir`.
pub fn plot_sweep(sw: &Sweep, dir: &Path) -> Result<Vec<PathBuf>, McError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| McError::Io(format!("cannot create {}: {e}", dir.display())))?;
    let mut written = Vec::new();
    let name = format!("sweep_{}", format!("{:?}", sw.parameter).to_lowercase());
    save_both!(written, dir, name, (1400, 560), draw_sweep, sw);
    Ok(written)
}

fn log_range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for v in vals.filter(|v| v.is_finite() && *v > 0.0) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.1, 10.0);
    }
    let lo = 10f64.powf(lo.log10().floor());
    let hi = 10f64.powf((hi.log10() + 0.05).ceil());
    (lo, hi.max(lo * 10.0))
}

fn draw_u_k2<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, rep: &Report) -> Result<(), McError> {
    let panels = root.split_evenly((1, 2));
    let frames = [
        "frame A: artefact origin in the camera frame",
        "frame B: camera centre in the artefact frame",
    ];
    for (f, area) in panels.iter().enumerate() {
        let vals = (0..3)
            .flat_map(|s| (0..6).map(move |d| (s, d)))
            .map(|(s, d)| rep.mc.stats[s][f].u_k2()[d]);
        let (lo, hi) = log_range(vals);
        let mut chart = ChartBuilder::on(area)
            .caption(frames[f], ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5f64..5.5f64, (lo..hi).log_scale())
            .map_err(perr)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(6)
            .x_label_formatter(&|x| {
                let i = x.round() as i64;
                if (0..6).contains(&i) && (x - i as f64).abs() < 1e-6 {
                    let unit = if i < 3 { "µm" } else { "arcsec" };
                    format!("{} ({unit})", DOF_LABELS[i as usize])
                } else {
                    String::new()
                }
            })
            .y_desc("U (k = 2)")
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(perr)?;
        for (s, solver) in Mode::ALL.iter().enumerate() {
            let c = SOLVER_COLOURS[s];
            let bars = (0..6).map(|d| {
                let x0 = d as f64 - 0.36 + 0.24 * s as f64;
                let v = rep.mc.stats[s][f].u_k2()[d].max(lo);
                Rectangle::new([(x0, lo), (x0 + 0.22, v)], c.filled())
            });
            chart
                .draw_series(bars)
                .map_err(perr)?
                .label(solver.name())
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], c.filled()));
            // GUM values as black ticks on the bars.
            let ticks = (0..6).map(|d| {
                let x0 = d as f64 - 0.36 + 0.24 * s as f64;
                let v = 2.0 * rep.gum.u(s, f, d);
                PathElement::new(vec![(x0, v), (x0 + 0.22, v)], BLACK.stroke_width(2))
            });
            chart.draw_series(ticks).map_err(perr)?;
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .label_font(("sans-serif", 15))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(perr)?;
    }
    Ok(())
}

fn corr_colour(r: f64) -> RGBColor {
    if !r.is_finite() {
        return RGBColor(200, 200, 200);
    }
    let r = r.clamp(-1.0, 1.0);
    let t = (r.abs() * 255.0) as u8;
    if r >= 0.0 {
        RGBColor(255, 255 - t, 255 - t)
    } else {
        RGBColor(255 - t, 255 - t, 255)
    }
}

fn draw_corr<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, rep: &Report) -> Result<(), McError> {
    let panels = root.split_evenly((1, 2));
    for (f, area) in panels.iter().enumerate() {
        let c = rep.mc.correlation(0, f);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("6-DOF correlation, frame {}", ["A", "B"][f]),
                ("sans-serif", 20),
            )
            .margin(15)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(-1f64..6f64, 6f64..-1f64)
            .map_err(perr)?;
        // Row and column labels in the extra row and column at -1 (no axes: the cells are the
        // whole picture).
        let labels = (0..6).flat_map(|i| {
            [
                Text::new(DOF_LABELS[i], (i as f64 + 0.35, -0.55), ("sans-serif", 17).into_font()),
                Text::new(DOF_LABELS[i], (-0.75, i as f64 + 0.4), ("sans-serif", 17).into_font()),
            ]
        });
        chart.draw_series(labels).map_err(perr)?;
        let cells = (0..6).flat_map(|i| (0..6).map(move |j| (i, j)));
        chart
            .draw_series(cells.clone().map(|(i, j)| {
                Rectangle::new(
                    [(j as f64, i as f64), (j as f64 + 1.0, i as f64 + 1.0)],
                    corr_colour(c[i][j]).filled(),
                )
            }))
            .map_err(perr)?;
        chart
            .draw_series(cells.map(|(i, j)| {
                let txt = if c[i][j].is_finite() {
                    format!("{:+.2}", c[i][j])
                } else {
                    "n/a".into()
                };
                Text::new(
                    txt,
                    (j as f64 + 0.22, i as f64 + 0.4),
                    ("sans-serif", 16)
                        .into_font()
                        .color(if c[i][j].abs() > 0.7 { &WHITE } else { &BLACK }),
                )
            }))
            .map_err(perr)?;
    }
    Ok(())
}

fn draw_hist<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rep: &Report,
    s: usize,
    f: usize,
) -> Result<(), McError> {
    let title = format!(
        "{} errors, frame {} ({} trials); line: GUM normal density",
        Mode::ALL[s].name(),
        ["A", "B"][f],
        rep.mc.converged
    );
    let (top, body) = root.split_vertically(40);
    top.draw(&Text::new(title, (20, 10), ("sans-serif", 20).into_font()))
        .map_err(perr)?;
    let panels = body.split_evenly((2, 3));
    for (d, area) in panels.iter().enumerate() {
        let k = output_index(s, f, d);
        let vals = &rep.mc.outcome.values[k];
        let st = &rep.mc.stats[s][f];
        let (m, u) = (st.mean[d], st.u[d]);
        let (lo, hi) = if u > 0.0 {
            (m - 4.5 * u, m + 4.5 * u)
        } else {
            (m - 1.0, m + 1.0)
        };
        const BINS: usize = 60;
        let w = (hi - lo) / BINS as f64;
        let mut counts = [0usize; BINS];
        for v in vals {
            let b = ((*v as f64 - lo) / w).floor();
            if b >= 0.0 && (b as usize) < BINS {
                counts[b as usize] += 1;
            }
        }
        let n = vals.len().max(1) as f64;
        let dens: Vec<f64> = counts.iter().map(|c| *c as f64 / (n * w)).collect();
        let ug = rep.gum.u(s, f, d);
        let peak = dens.iter().cloned().fold(0.0, f64::max).max(if ug > 0.0 {
            1.0 / (ug * (2.0 * std::f64::consts::PI).sqrt())
        } else {
            0.0
        });
        let unit = if d < 3 { "µm" } else { "arcsec" };
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{} ({unit}): u = {}", DOF_LABELS[d], super::report::fmt(u)),
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(10)
            .build_cartesian_2d(lo..hi, 0.0..peak * 1.1)
            .map_err(perr)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(0)
            .x_labels(5)
            .x_label_formatter(&|x| super::report::fmt(*x))
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(perr)?;
        chart
            .draw_series(dens.iter().enumerate().map(|(b, h)| {
                let x0 = lo + b as f64 * w;
                Rectangle::new([(x0, 0.0), (x0 + w, *h)], SOLVER_COLOURS[s].mix(0.6).filled())
            }))
            .map_err(perr)?;
        if ug > 0.0 {
            let y0 = rep.gum.y[k];
            let pdf = (0..=200).map(|i| {
                let x = lo + (hi - lo) * i as f64 / 200.0;
                let z = (x - y0) / ug;
                (x, (-0.5 * z * z).exp() / (ug * (2.0 * std::f64::consts::PI).sqrt()))
            });
            chart
                .draw_series(LineSeries::new(pdf, BLACK.stroke_width(2)))
                .map_err(perr)?;
        }
    }
    Ok(())
}

fn draw_sweep<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, sw: &Sweep) -> Result<(), McError> {
    let panels = root.split_evenly((1, 2));
    let pts: Vec<_> = sw
        .points
        .iter()
        .filter_map(|p| p.ratio().map(|r| (p.value, r)))
        .collect();
    let (xlo, xhi) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (v, _)| {
        (a.min(*v), b.max(*v))
    });
    let (xlo, xhi) = if xlo < xhi { (xlo, xhi) } else { (xlo - 1.0, xlo + 1.0) };
    let pad = 0.03 * (xhi - xlo);
    for (f, area) in panels.iter().enumerate() {
        let (lo, hi) = log_range(pts.iter().flat_map(|(_, r)| r[f].iter().copied()));
        let lo = lo.min(0.5);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("U(6-DOF) / U(4-DOF), frame {}", ["A", "B"][f]),
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(xlo - pad..xhi + pad, (lo..hi).log_scale())
            .map_err(perr)?;
        chart
            .configure_mesh()
            .x_desc(sw.parameter.label())
            .y_desc("ratio of U (k = 2)")
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(perr)?;
        // Translations wide with triangles, rotations narrow with dots on top: in frame B the
        // Tx and Ry (Ty and Rx) curves coincide and both stay visible.
        for d in 0..6 {
            let c = DOF_COLOURS[d];
            let (w, r) = if d < 3 { (5, 8) } else { (2, 4) };
            let line: Vec<(f64, f64)> = pts.iter().map(|(v, r)| (*v, r[f][d])).collect();
            chart
                .draw_series(LineSeries::new(line.clone(), c.stroke_width(w)))
                .map_err(perr)?
                .label(DOF_LABELS[d])
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(w)));
            if d < 3 {
                chart
                    .draw_series(line.into_iter().map(|p| TriangleMarker::new(p, r, c.filled())))
                    .map_err(perr)?;
            } else {
                chart
                    .draw_series(line.into_iter().map(|p| Circle::new(p, r, c.filled())))
                    .map_err(perr)?;
            }
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .label_font(("sans-serif", 15))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(perr)?;
    }
    Ok(())
}
