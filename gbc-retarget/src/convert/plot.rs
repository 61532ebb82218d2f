//! Per-clip PNG: a few joint channels raw vs filtered with the cycle marked (like the paper's
//! Fig. 5), and the foot contacts with their phase (Fig. 9).

use std::path::Path;

use plotters::prelude::*;

use crate::png::{FONT, PlotResult, write_atomically};

use gbc_core::reference::ReferenceClip;

use crate::postprocess::RobotTrajectory;

/// The `k` joint channels that move most (largest variance of the filtered signal).
pub fn busiest_channels(clip: &ReferenceClip, k: usize) -> Vec<usize> {
    let (n, nd) = (clip.num_frames, clip.num_dofs());
    let Ok(q) = clip.get("dof_pos") else {
        return vec![];
    };
    let mut var: Vec<(f64, usize)> = (0..nd)
        .map(|d| {
            let m = (0..n).map(|t| q[t * nd + d] as f64).sum::<f64>() / n.max(1) as f64;
            let v = (0..n)
                .map(|t| (q[t * nd + d] as f64 - m).powi(2))
                .sum::<f64>();
            (v, d)
        })
        .collect();
    var.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    var.into_iter().take(k).map(|(_, d)| d).collect()
}

/// Writes the plot of `clip` (filtered) against `raw` (resampled, unfiltered) to `path`
/// (written beside under a temporary name, then renamed: never half a PNG).
pub fn plot_clip(path: &Path, clip: &ReferenceClip, raw: &RobotTrajectory) -> PlotResult<()> {
    write_atomically(path, |tmp| draw(tmp, clip, raw))
}

fn draw(path: &Path, clip: &ReferenceClip, raw: &RobotTrajectory) -> PlotResult<()> {
    let (n, nd, fps) = (clip.num_frames, clip.num_dofs(), clip.fps as f64);
    let q = clip.get("dof_pos")?;
    let channels = busiest_channels(clip, 4);
    let t_end = clip.duration_s().max(1e-3) as f64;
    let time = |t: usize| t as f64 / fps;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &d in &channels {
        for t in 0..n {
            for v in [
                q[t * nd + d],
                raw.dof_pos.get(t * nd + d).copied().unwrap_or(0.0),
            ] {
                lo = lo.min(v as f64);
                hi = hi.max(v as f64);
            }
        }
    }
    if !(lo.is_finite() && hi > lo) {
        (lo, hi) = (-1.0, 1.0);
    }
    let pad = 0.08 * (hi - lo);
    let (lo, hi) = (lo - pad, hi + pad);

    let root = BitMapBackend::new(path, (1200, 820)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(540);
    let cycle = clip
        .cycle
        .map(|[i, j]| format!(", cycle [{:.2} s, {:.2} s]", time(i), time(j)))
        .unwrap_or_else(|| ", no cycle".into());
    let mut chart = ChartBuilder::on(&top)
        .caption(
            format!("{}: joints, raw (light) vs filtered{cycle}", clip.name),
            (FONT, 20),
        )
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_end, lo..hi)?;
    chart
        .configure_mesh()
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .x_desc("time (s)")
        .y_desc("joint position (rad)")
        .draw()?;
    if let Some([i, j]) = clip.cycle {
        chart.draw_series(std::iter::once(Rectangle::new(
            [(time(i), lo), (time(j), hi)],
            RGBColor(120, 200, 120).mix(0.15).filled(),
        )))?;
        for t in [i, j] {
            chart.draw_series(LineSeries::new(
                [(time(t), lo), (time(t), hi)],
                BLACK.stroke_width(2),
            ))?;
        }
    }
    for (k, &d) in channels.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let raw_pts =
            (0..n.min(raw.num_frames())).map(|t| (time(t), raw.dof_pos[t * nd + d] as f64));
        chart.draw_series(LineSeries::new(raw_pts, color.mix(0.35).stroke_width(1)))?;
        chart
            .draw_series(LineSeries::new(
                (0..n).map(|t| (time(t), q[t * nd + d] as f64)),
                color.stroke_width(2),
            ))?
            .label(clip.dof_names[d].clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;

    // Contacts: one band per foot, shaded while in contact, with sin(phase) drawn over it.
    let nf = clip.feet.len().max(1);
    let contact = clip.get("feet_contact")?;
    let phase = clip.get("feet_phase")?;
    let mut c2 = ChartBuilder::on(&bottom)
        .caption("foot contact (shaded) and contact phase sin", (FONT, 18))
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_end, -1.3..(2.6 * nf as f64 - 1.3))?;
    c2.configure_mesh()
        .x_desc("time (s)")
        .disable_y_mesh()
        .draw()?;
    for (k, foot) in clip.feet.iter().enumerate() {
        let base = 2.6 * k as f64;
        let color = Palette99::pick(k + 5).to_rgba();
        let mut t = 0;
        while t < n {
            if contact[t * clip.feet.len() + k] > 0.5 {
                let start = t;
                while t < n && contact[t * clip.feet.len() + k] > 0.5 {
                    t += 1;
                }
                c2.draw_series(std::iter::once(Rectangle::new(
                    [(time(start), base - 1.1), (time(t - 1), base + 1.1)],
                    color.mix(0.25).filled(),
                )))?;
            } else {
                t += 1;
            }
        }
        c2.draw_series(LineSeries::new(
            (0..n).map(|t| (time(t), base + phase[(t * clip.feet.len() + k) * 2] as f64)),
            color.stroke_width(2),
        ))?
        .label(foot.clone())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    c2.configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
