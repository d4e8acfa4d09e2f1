//! PNG figures of the CLI (drawing only; the numbers come from the library).

use std::path::Path;

use driveline::compensator::study::TemplateStudy;
use driveline::templates::{Plane, to_plane};
use plotters::prelude::*;

/// Fonts tried for labels, after `$DRIVELINE_FONT`.
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
    "C:\\Windows\\Fonts\\arial.ttf",
];

fn register_font() -> Result<(), String> {
    let env = std::env::var("DRIVELINE_FONT").ok();
    let candidates = env.iter().map(String::as_str).chain(FONT_PATHS.iter().copied());
    for path in candidates {
        if let Ok(bytes) = std::fs::read(path) {
            // plotters keeps fonts for the life of the process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                return Ok(());
            }
        }
    }
    Err("no TrueType font found for the figure's labels: set DRIVELINE_FONT=/path/to/font.ttf".into())
}

/// Fig. 9 of the paper: the templates at each design frequency on Nichols axes, without (red
/// crosses) and with (blue circles) the compensator.
pub fn templates_png(study: &TemplateStudy, path: &Path) -> Result<(), String> {
    register_font()?;
    let err = |e: &dyn std::fmt::Display| format!("cannot draw {}: {e}", path.display());
    let n = study.omegas.len().max(1);
    let cols = n.min(4);
    let rows = n.div_ceil(cols);
    let root = BitMapBackend::new(path, (360 * cols as u32, 330 * rows as u32 + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (title, body) = root.split_vertically(40);
    let caption = format!(
        "Templates (Nichols plane, {} per N·m): × without, o with inverse compensator (ωb = {} rad/s)",
        study.settings.output.name(),
        study.omega_b
    );
    title.draw_text(&caption, &("sans-serif", 18).into_text_style(&title), (12, 12)).map_err(|e| err(&e))?;
    let panels = body.split_evenly((rows, cols));
    for (k, panel) in panels.iter().enumerate().take(study.omegas.len()) {
        let all: Vec<_> = study.plant.iter().chain(&study.compensated).map(|r| r[k]).collect();
        let xy = to_plane(&all, Plane::Nichols);
        if xy.len() != all.len() {
            continue; // a zero or non-finite response has no Nichols point
        }
        let (off, on) = xy.split_at(study.plant.len());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in &xy {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        let (px, py) = (((x1 - x0) * 0.08).max(0.5), ((y1 - y0) * 0.08).max(0.5));
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("ω = {} rad/s", study.omegas[k]), ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(34)
            .y_label_area_size(52)
            .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("phase [deg]")
            .y_desc("magnitude [dB]")
            .x_labels(5)
            .y_labels(5)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
        chart.draw_series(off.iter().map(|&p| Cross::new(p, 4, RED.stroke_width(2)))).map_err(|e| err(&e))?;
        chart.draw_series(on.iter().map(|&p| Circle::new(p, 4, BLUE.stroke_width(2)))).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))
}
