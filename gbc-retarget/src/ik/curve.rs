//! The IK network's learning curve: training loss and validation end-effector error over the
//! steps, recorded by [`super::train::train`] and drawn as a PNG.

use std::path::Path;

use plotters::prelude::*;

use crate::png::{FONT, PlotResult, write_atomically};
use serde::{Deserialize, Serialize};

/// A named, coloured line of `(step, value)` points.
type Series = (&'static str, RGBColor, Vec<(f64, f64)>);

/// What training recorded along the way.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LearningCurve {
    /// `(step, total loss, RMS of the L_dist residual in m)`, every [`TRAIN_EVERY`] steps.
    pub train: Vec<(usize, f64, f64)>,
    /// `(step, validation mean, validation median)` end-effector error (m), at step 0 and every
    /// `eval_every` steps.
    pub val: Vec<(usize, f64, f64)>,
}

/// Where the learning curve of the checkpoint `ckpt` goes: `NAME.learning_curve.png` beside it.
pub fn curve_path(ckpt: &Path) -> std::path::PathBuf {
    ckpt.with_extension("learning_curve.png")
}

/// Steps between two recorded training losses.
pub const TRAIN_EVERY: usize = 25;

/// Draws `curve` to `path` (PNG, written under a temporary name and renamed: never half a
/// file): the training loss on a log scale above, the validation errors below.
pub fn plot_learning_curve(path: &Path, curve: &LearningCurve, title: &str) -> PlotResult<()> {
    write_atomically(path, |tmp| draw(tmp, curve, title))
}

fn draw(path: &Path, curve: &LearningCurve, title: &str) -> PlotResult<()> {
    let last = |v: &[(usize, f64, f64)]| v.last().map_or(1, |p| p.0);
    let steps = last(&curve.train).max(last(&curve.val)).max(1) as f64;
    let root = BitMapBackend::new(path, (1000, 760)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(380);

    let finite = |x: f64| x.is_finite() && x > 0.0;
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for &(_, l, _) in &curve.train {
        if finite(l) {
            lo = lo.min(l);
            hi = hi.max(l);
        }
    }
    if !(lo.is_finite() && hi > lo) {
        (lo, hi) = (1e-3, 1.0);
    }
    let mut c = ChartBuilder::on(&top)
        .caption(format!("{title}: training loss"), (FONT, 20))
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..steps, (lo * 0.8..hi * 1.25).log_scale())?;
    c.configure_mesh()
        .label_style((FONT, 13))
        .x_desc("step")
        .y_desc("loss")
        .draw()?;
    c.draw_series(LineSeries::new(
        curve
            .train
            .iter()
            .filter(|p| finite(p.1))
            .map(|&(s, l, _)| (s as f64, l)),
        BLUE.stroke_width(2),
    ))?;

    let top_err = curve
        .val
        .iter()
        .flat_map(|&(_, a, b)| [a, b])
        .chain(curve.train.iter().map(|p| p.2))
        .filter(|x| x.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let mut c = ChartBuilder::on(&bottom)
        .caption("end-effector error (m)", (FONT, 20))
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..steps, 0.0..top_err * 1.1)?;
    c.configure_mesh()
        .label_style((FONT, 13))
        .x_desc("step")
        .y_desc("m")
        .draw()?;
    let series: [Series; 3] = [
        (
            "validation mean",
            RED,
            curve.val.iter().map(|&(s, m, _)| (s as f64, m)).collect(),
        ),
        (
            "validation median",
            RGBColor(230, 140, 0),
            curve.val.iter().map(|&(s, _, m)| (s as f64, m)).collect(),
        ),
        (
            "training batch L_dist RMS",
            RGBColor(90, 90, 220),
            curve.train.iter().map(|&(s, _, r)| (s as f64, r)).collect(),
        ),
    ];
    for (name, color, pts) in series {
        let pts: Vec<(f64, f64)> = pts.into_iter().filter(|p| p.1.is_finite()).collect();
        c.draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        if name.starts_with("validation") {
            c.draw_series(pts.into_iter().map(|p| Circle::new(p, 3, color.filled())))?;
        }
    }
    c.configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
