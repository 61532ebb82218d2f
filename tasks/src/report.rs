//! Training curves as PNG (what a person looks at first after a run).

use std::path::Path;

use plotters::prelude::*;

use gbc_core::io::{PLOT_FONT as FONT, atomic_write_with};

/// The y range of the finite `ys` padded by 5 % (+-1 around a constant, `[0, 1]` for none).
fn padded_range(ys: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = ys
        .filter(|y| y.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
    if lo.is_finite() && hi > lo {
        (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
    } else if lo.is_finite() {
        (lo - 1.0, lo + 1.0)
    } else {
        (0.0, 1.0)
    }
}

/// Plots `series` (name, per-iteration values; NaN = no value yet) against the iteration into
/// `path`, one panel per series. Written to a temporary file and renamed.
pub fn plot_curves(path: &Path, title: &str, series: &[(&str, Vec<f64>)]) -> anyhow::Result<()> {
    atomic_write_with(path, |tmp| {
        let root =
            BitMapBackend::new(tmp, (900, 300 * series.len().max(1) as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, (FONT, 22))?;
        let panels = root.split_evenly((series.len().max(1), 1));
        for ((name, ys), area) in series.iter().zip(panels.iter()) {
            let pts: Vec<(f64, f64)> = ys
                .iter()
                .enumerate()
                .filter(|(_, y)| y.is_finite())
                .map(|(i, &y)| (i as f64, y))
                .collect();
            let (lo, hi) = padded_range(pts.iter().map(|p| p.1));
            let mut chart = ChartBuilder::on(area)
                .caption(*name, (FONT, 16))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..(ys.len().max(2) - 1) as f64, lo..hi)?;
            chart
                .configure_mesh()
                .x_desc("iteration")
                .label_style((FONT, 13))
                .draw()?;
            chart.draw_series(LineSeries::new(pts, &BLUE))?;
        }
        root.present()?;
        Ok(())
    })
}

/// Plots several series in one chart with a legend (e.g. every reward term), written
/// atomically like [`plot_curves`].
pub fn plot_lines(path: &Path, title: &str, series: &[(String, Vec<f64>)]) -> anyhow::Result<()> {
    atomic_write_with(path, |tmp| {
        let root = BitMapBackend::new(tmp, (1000, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let n = series.iter().map(|(_, ys)| ys.len()).fold(2, usize::max);
        let (lo, hi) = padded_range(series.iter().flat_map(|(_, ys)| ys.iter().copied()));
        let lines: Vec<(&str, Vec<(f64, f64)>)> = series
            .iter()
            .map(|(name, ys)| {
                let pts = ys
                    .iter()
                    .enumerate()
                    .filter(|(_, y)| y.is_finite())
                    .map(|(i, &y)| (i as f64, y))
                    .collect();
                (name.as_str(), pts)
            })
            .collect();
        let lines: Vec<(&str, &[(f64, f64)])> =
            lines.iter().map(|(l, p)| (*l, p.as_slice())).collect();
        legend_chart(
            &root,
            (title, 20, 10),
            (0.0..(n - 1) as f64, lo..hi),
            &lines,
            SeriesLabelPosition::UpperLeft,
        )?;
        root.present()?;
        Ok(())
    })
}

/// One chart of labelled lines (one colour each) with a legend on `area`: the body of
/// [`plot_lines`] and of each panel of [`plot_compare`]. `caption` is (text, font size, margin).
fn legend_chart(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    (caption, size, margin): (&str, u32, u32),
    (x, y): (std::ops::Range<f64>, std::ops::Range<f64>),
    lines: &[(&str, &[(f64, f64)])],
    legend: SeriesLabelPosition,
) -> anyhow::Result<()> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, size))
        .margin(margin)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc("iteration")
        .label_style((FONT, 13))
        .draw()?;
    for (i, (label, pts)) in lines.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FONT, 13))
        .position(legend)
        .draw()?;
    Ok(())
}

/// The plots of one training stage in `dir`: `learning_curve.png` (episode return and length,
/// step reward), `rewards.png` (every reward term's episode mean) and, when the task has
/// curricula, `curriculum.png` (their levels).
pub fn plot_stage(
    dir: &Path,
    title: &str,
    stats: &[gbc_rl::runners::IterationStats],
) -> anyhow::Result<()> {
    if stats.is_empty() {
        return Ok(());
    }
    let col = |f: &dyn Fn(&gbc_rl::runners::IterationStats) -> f64| -> Vec<f64> {
        stats.iter().map(f).collect()
    };
    let curves = [
        (
            "mean episode return",
            col(&|s| s.mean_episode_return.unwrap_or(f64::NAN)),
        ),
        (
            "mean episode length (steps)",
            col(&|s| s.mean_episode_length.unwrap_or(f64::NAN)),
        ),
        ("mean step reward", col(&|s| s.mean_step_reward)),
    ];
    let mut keys: Vec<&String> = stats.iter().flat_map(|s| s.extras.keys()).collect();
    keys.sort();
    keys.dedup();
    let series = |prefix: &str| -> Vec<(String, Vec<f64>)> {
        keys.iter()
            .filter_map(|k| k.strip_prefix(prefix).map(|n| (k, n)))
            .map(|(k, n)| {
                (
                    n.to_string(),
                    col(&|s| s.extras.get(*k).copied().unwrap_or(f64::NAN)),
                )
            })
            .collect()
    };
    draw_stage(
        dir,
        title,
        &curves,
        &series("Episode_Reward/"),
        &series("Curriculum/"),
    )
}

/// Writes the three plots of a stage: `learning_curve.png` from `curves`, `rewards.png` and
/// `curriculum.png` from the reward-term and curriculum series when there are any.
fn draw_stage(
    dir: &Path,
    title: &str,
    curves: &[(&str, Vec<f64>)],
    rewards: &[(String, Vec<f64>)],
    levels: &[(String, Vec<f64>)],
) -> anyhow::Result<()> {
    plot_curves(&dir.join("learning_curve.png"), title, curves)?;
    if !rewards.is_empty() {
        plot_lines(
            &dir.join("rewards.png"),
            &format!("{title}: reward terms (episode mean per second)"),
            rewards,
        )?;
    }
    if !levels.is_empty() {
        plot_lines(
            &dir.join("curriculum.png"),
            &format!("{title}: curriculum levels"),
            levels,
        )?;
    }
    Ok(())
}

/// Redraws the plots of [`plot_stage`] from a stage folder's `progress.csv` (for a run that was
/// interrupted before its stage ended, or to redraw an old one). `dir` is a stage folder or a
/// run folder (then every stage folder in it); returns the stage folders drawn.
pub fn plot_from_csv(dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let csv = dir.join("progress.csv");
    if !csv.is_file() {
        let mut done = vec![];
        for s in stage_dirs(dir)? {
            done.extend(plot_from_csv(&s)?);
        }
        return Ok(done);
    }
    let progress = Progress::read(&csv)?;
    let col = |name: &str| progress.col(name);
    let header = &progress.header;
    let title = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut curves = vec![];
    for (label, key) in [
        ("mean episode return", "Train/mean_reward"),
        ("mean episode length (steps)", "Train/mean_episode_length"),
        ("mean step reward", "Train/mean_step_reward"),
    ] {
        if let Some(c) = col(key) {
            curves.push((label, c));
        }
    }
    let series = |prefix: &str| -> Vec<(String, Vec<f64>)> {
        header
            .iter()
            .filter_map(|h| h.strip_prefix(prefix).map(|n| (h.as_str(), n)))
            .filter_map(|(h, n)| col(h).map(|c| (n.to_string(), c)))
            .collect()
    };
    draw_stage(
        dir,
        &title,
        &curves,
        &series("Episode/Episode_Reward/"),
        &series("Episode/Curriculum/"),
    )?;
    Ok(vec![dir.to_path_buf()])
}

/// A stage's `progress.csv`: the header and every row as numbers (NaN where empty).
struct Progress {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Progress {
    fn read(csv: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(csv).map_err(|e| anyhow::anyhow!("{}: {e}", csv.display()))?;
        let mut lines = text.lines();
        let header = lines
            .next()
            .ok_or_else(|| anyhow::anyhow!("{}: empty", csv.display()))?
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                l.split(',')
                    .map(|v| v.trim().parse::<f64>().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        Ok(Self { header, rows })
    }

    fn col(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.header.iter().position(|h| h == name)?;
        Some(
            self.rows
                .iter()
                .map(|r| r.get(i).copied().unwrap_or(f64::NAN))
                .collect(),
        )
    }
}

/// The columns [`plot_compare`] draws when none are named: what an ablation compares.
pub const COMPARE_COLUMNS: [&str; 4] = [
    "Train/mean_episode_length",
    "Episode/Curriculum/toddler",
    "Episode/Metrics/joint_pos_index_per_joint",
    "Episode/Metrics/lin_vel_index",
];

/// The stage folders of a run folder (those holding a `progress.csv`), in stage order.
fn stage_dirs(dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let mut stages: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("progress.csv").is_file())
        .collect();
    stages.sort();
    if stages.is_empty() {
        anyhow::bail!(
            "{}: neither a stage folder (progress.csv) nor a run folder with stages",
            dir.display()
        );
    }
    Ok(stages)
}

/// The stage folder of `dir`: `dir` itself when it holds a `progress.csv`, else the last
/// stage folder of a run (`2_dagger_stage2` after `1_dagger_stage1`).
fn last_stage(dir: &Path) -> anyhow::Result<std::path::PathBuf> {
    if dir.join("progress.csv").is_file() {
        return Ok(dir.to_path_buf());
    }
    let mut stages = stage_dirs(dir)?;
    Ok(stages.pop().unwrap_or_else(|| dir.to_path_buf()))
}

/// `(iteration, mean of the last n finite ys)` at every finite y; the iteration from `its`
/// (the CSV's column), else the row number from 1.
fn trailing_mean(its: Option<&[f64]>, ys: &[f64], n: usize) -> Vec<(f64, f64)> {
    let mut window = std::collections::VecDeque::with_capacity(n);
    let mut pts = vec![];
    for (i, &y) in ys.iter().enumerate() {
        if !y.is_finite() {
            continue;
        }
        if window.len() == n.max(1) {
            window.pop_front();
        }
        window.push_back(y);
        let x = its
            .and_then(|v| v.get(i).copied())
            .filter(|x| x.is_finite())
            .unwrap_or((i + 1) as f64);
        pts.push((x, window.iter().sum::<f64>() / window.len() as f64));
    }
    pts
}

/// Several runs on one figure, one panel per column of their `progress.csv` and one line per
/// run, against the logged iteration (a resumed run starts where it resumed; `until`: none
/// after it, for runs of unequal length), each point the mean of the last `smooth` finite
/// values. `runs` are (label, run or stage folder); a run
/// folder means its last stage. `columns` empty: the [`COMPARE_COLUMNS`] any run has; a
/// named column no run has is an error that names the closest one.
pub fn plot_compare(
    out: &Path,
    title: &str,
    runs: &[(String, std::path::PathBuf)],
    columns: &[String],
    smooth: usize,
    until: Option<f64>,
) -> anyhow::Result<()> {
    if runs.is_empty() {
        anyhow::bail!("compare: no run folders given");
    }
    let mut tables = vec![];
    for (label, dir) in runs {
        let csv = last_stage(dir)?.join("progress.csv");
        tables.push((label.as_str(), Progress::read(&csv)?));
    }
    let has = |c: &str| tables.iter().any(|(_, t)| t.header.iter().any(|h| h == c));
    let columns: Vec<String> = if columns.is_empty() {
        COMPARE_COLUMNS
            .iter()
            .filter(|c| has(c))
            .map(|c| c.to_string())
            .collect()
    } else {
        for c in columns {
            if !has(c) {
                let known = tables.iter().flat_map(|(_, t)| t.header.iter());
                let hint = gbc_core::config::closest(c, known.map(String::as_str))
                    .map(|b| format!(" (did you mean `{b}`?)"))
                    .unwrap_or_default();
                anyhow::bail!("columns: `{c}` is in none of the runs' progress.csv{hint}");
            }
        }
        columns.to_vec()
    };
    if columns.is_empty() {
        anyhow::bail!(
            "compare: the runs have none of the columns {COMPARE_COLUMNS:?}; name some with columns="
        );
    }
    let smooth = smooth.max(1);
    // Per run: its label and, per column, the (iteration, smoothed value) points.
    type Panels = Vec<Vec<(f64, f64)>>;
    let lines: Vec<(&str, Panels)> = tables
        .iter()
        .map(|(label, t)| {
            let its = t.col("iteration");
            let panels = columns
                .iter()
                .map(|c| {
                    let mut pts =
                        trailing_mean(its.as_deref(), &t.col(c).unwrap_or_default(), smooth);
                    pts.retain(|p| until.is_none_or(|u| p.0 <= u));
                    pts
                })
                .collect();
            (*label, panels)
        })
        .collect();
    atomic_write_with(out, |tmp| {
        let root = BitMapBackend::new(tmp, (1000, 320 * columns.len() as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, (FONT, 22))?;
        let areas = root.split_evenly((columns.len(), 1));
        for (k, (column, area)) in columns.iter().zip(areas.iter()).enumerate() {
            let all = || lines.iter().flat_map(|(_, p)| p[k].iter());
            let x_hi = all().map(|p| p.0).fold(2.0, f64::max);
            let x_lo = all().map(|p| p.0).fold(x_hi, f64::min).min(x_hi - 1.0);
            let (lo, hi) = padded_range(all().map(|p| p.1));
            let caption = if smooth > 1 {
                format!("{column} (mean of {smooth})")
            } else {
                column.clone()
            };
            let panel: Vec<(&str, &[(f64, f64)])> =
                lines.iter().map(|(l, p)| (*l, p[k].as_slice())).collect();
            legend_chart(
                area,
                (&caption, 16, 8),
                (x_lo..x_hi, lo..hi),
                &panel,
                SeriesLabelPosition::UpperRight,
            )?;
        }
        root.present()?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_redrawn_from_a_progress_csv() {
        let run = tempfile::tempdir().unwrap();
        let stage = run.path().join("1_ppo");
        std::fs::create_dir(&stage).unwrap();
        std::fs::write(
            stage.join("progress.csv"),
            "iteration,Train/mean_reward,Train/mean_episode_length,Train/mean_step_reward,\
             Episode/Episode_Reward/alive,Episode/Curriculum/toddler\n\
             1,NaN,NaN,0.1,0.5,1.0\n2,3.0,40,0.2,0.6,0.9\n3,4.0,60,0.3,0.7,0.8\n",
        )
        .unwrap();
        assert_eq!(
            plot_from_csv(run.path()).unwrap(),
            std::slice::from_ref(&stage)
        );
        for png in ["learning_curve.png", "rewards.png", "curriculum.png"] {
            let b = std::fs::read(stage.join(png)).unwrap();
            assert_eq!(&b[1..4], b"PNG", "{png}");
        }
        let e = plot_from_csv(&stage.join("nope")).unwrap_err().to_string();
        assert!(e.contains("nope"), "{e}");
    }

    #[test]
    fn runs_compared_on_one_figure() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a");
        // A run folder with two stages: the comparison reads the last one.
        for (stage, csv) in [
            (
                "1_dagger_stage1",
                "iteration,Train/mean_episode_length\n1,5\n",
            ),
            (
                "2_dagger_stage2",
                "iteration,Train/mean_episode_length,Episode/Curriculum/toddler\n\
                 1,10,1.0\n2,NaN,1.0\n3,30,0.9\n",
            ),
        ] {
            std::fs::create_dir_all(a.join(stage)).unwrap();
            std::fs::write(a.join(stage).join("progress.csv"), csv).unwrap();
        }
        let b = dir.path().join("b");
        std::fs::create_dir(&b).unwrap();
        std::fs::write(
            b.join("progress.csv"),
            "iteration,Train/mean_episode_length\n101,40\n102,50\n",
        )
        .unwrap();
        assert_eq!(last_stage(&a).unwrap(), a.join("2_dagger_stage2"));
        let t = Progress::read(&a.join("2_dagger_stage2/progress.csv")).unwrap();
        let its = t.col("iteration");
        let len = t.col("Train/mean_episode_length").unwrap();
        // The empty value is skipped, not averaged as 0.
        assert_eq!(
            trailing_mean(its.as_deref(), &len, 2),
            vec![(1.0, 10.0), (3.0, 20.0)]
        );
        assert_eq!(
            trailing_mean(None, &[1.0, 1.0, 0.5], 2),
            vec![(1.0, 1.0), (2.0, 1.0), (3.0, 0.75)]
        );
        let runs = vec![("a".to_string(), a.clone()), ("b".to_string(), b.clone())];
        let out = dir.path().join("cmp.png");
        plot_compare(&out, "ablation", &runs, &[], 2, Some(2.0)).unwrap();
        assert_eq!(&std::fs::read(&out).unwrap()[1..4], b"PNG");
        // A column no run has is refused with the closest name.
        let e = plot_compare(
            &out,
            "t",
            &runs,
            &["Train/mean_episode_lenght".into()],
            1,
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("did you mean `Train/mean_episode_length`"),
            "{e}"
        );
        let e = plot_compare(
            &out,
            "t",
            &[("x".into(), dir.path().join("nope"))],
            &[],
            1,
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("nope"), "{e}");
    }
}
