//! Training curves as PNG (what a person looks at first after a run).

use std::path::Path;

use plotters::prelude::*;

/// Plots `series` (name, per-iteration values; NaN = no value yet) against the iteration into
/// `path`, one panel per series. Written to a temporary file and renamed.
pub fn plot_curves(path: &Path, title: &str, series: &[(&str, Vec<f64>)]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp.png");
    {
        let root =
            BitMapBackend::new(&tmp, (900, 300 * series.len().max(1) as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 22))?;
        let panels = root.split_evenly((series.len().max(1), 1));
        for ((name, ys), area) in series.iter().zip(panels.iter()) {
            let pts: Vec<(f64, f64)> = ys
                .iter()
                .enumerate()
                .filter(|(_, y)| y.is_finite())
                .map(|(i, &y)| (i as f64, y))
                .collect();
            let (lo, hi) = pts
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p.1), b.max(p.1))
                });
            let (lo, hi) = if lo.is_finite() && hi > lo {
                (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
            } else if lo.is_finite() {
                (lo - 1.0, lo + 1.0)
            } else {
                (0.0, 1.0)
            };
            let mut chart = ChartBuilder::on(area)
                .caption(*name, ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..(ys.len().max(2) - 1) as f64, lo..hi)?;
            chart.configure_mesh().x_desc("iteration").draw()?;
            chart.draw_series(LineSeries::new(pts, &BLUE))?;
        }
        root.present()?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}
