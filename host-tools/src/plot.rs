//! PNG plots: one episode's scores and alarms against the supervisor's labels, per-round
//! system metrics, training curves, and bars per method.
//!
//! Rendering uses plotters' bitmap backend with a font compiled into the binary (DejaVu Sans,
//! `assets/`), so plotting needs no system font library and gives the same picture everywhere.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;
use plotters::style::FontStyle;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are a valid TrueType font compiled in; failure would be a build defect.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One episode as the monitor saw it, step by step (all vectors have the episode's length).
#[derive(Clone, Debug, Default)]
pub struct EpisodeTimeline {
    pub title: String,
    /// Smoothed OOD score per step (`None` while warming up or on untrusted input).
    pub ood_score: Vec<Option<f32>>,
    pub ood_threshold: f32,
    /// Failure score (fraction of futures classified as failure) per step.
    pub failure_score: Vec<Option<f32>>,
    pub failure_threshold: f32,
    /// The monitor asked for help.
    pub alarms: Vec<bool>,
    /// The supervisor's pre-intervention (failure) labels.
    pub human_failure: Vec<bool>,
    /// The supervisor was in control.
    pub human_control: Vec<bool>,
    /// Optional second alarm row (e.g. the float monitor or a baseline), with its label.
    pub other_alarms: Option<(String, Vec<bool>)>,
}

/// Draws a chart's legend, in one style for every plot.
fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Result<()> {
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE.mix(0.8)).draw().map_err(err)
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plot: {e:?}")
}

/// Writes a three-panel PNG: OOD score with its threshold, failure score with its threshold, and
/// event rows (alarms, human failure labels, human control) on one time axis.
pub fn plot_episode(path: &Path, t: &EpisodeTimeline) -> Result<()> {
    register_font();
    let steps = t.alarms.len().max(1);
    let root = BitMapBackend::new(path, (1200, 720)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&t.title, ("sans-serif", 22)).map_err(err)?;
    let panels = root.split_evenly((3, 1));

    let score_panel = |area: &DrawingArea<BitMapBackend, _>,
                       name: &str,
                       values: &[Option<f32>],
                       threshold: f32,
                       colour: RGBColor|
     -> Result<()> {
        let top = values.iter().flatten().fold(threshold * 1.5, |m, v| m.max(*v)).max(1e-3);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(24)
            .y_label_area_size(56)
            .caption(name, ("sans-serif", 16))
            .build_cartesian_2d(0..steps, 0f32..top * 1.05)
            .map_err(err)?;
        chart.configure_mesh().x_desc("step").light_line_style(WHITE.mix(0.0)).draw().map_err(err)?;
        // Draw each contiguous run of scored steps as its own line (gaps where no score).
        let mut run: Vec<(usize, f32)> = Vec::new();
        for (i, v) in values.iter().enumerate() {
            match v {
                Some(v) => run.push((i, *v)),
                None if !run.is_empty() => {
                    chart.draw_series(LineSeries::new(run.drain(..), colour.stroke_width(2))).map_err(err)?;
                }
                None => {}
            }
        }
        if !run.is_empty() {
            chart.draw_series(LineSeries::new(run, colour.stroke_width(2))).map_err(err)?;
        }
        chart
            .draw_series(LineSeries::new(
                [(0, threshold), (steps, threshold)],
                BLACK.mix(0.6).stroke_width(1),
            ))
            .map_err(err)?
            .label(format!("threshold {threshold:.4}"))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK));
        legend(&mut chart)?;
        Ok(())
    };
    score_panel(&panels[0], "OOD score (kNN to demo latents)", &t.ood_score, t.ood_threshold, BLUE)?;
    score_panel(
        &panels[1],
        "failure score (fraction of futures)",
        &t.failure_score,
        t.failure_threshold,
        RED,
    )?;

    let mut rows: Vec<(&str, &[bool], RGBColor)> = vec![
        ("monitor asks for help", &t.alarms, RED),
        ("human: failure (pre-intervention)", &t.human_failure, RGBColor(230, 140, 0)),
        ("human in control", &t.human_control, RGBColor(0, 140, 0)),
    ];
    if let Some((name, alarms)) = &t.other_alarms {
        rows.insert(1, (name.as_str(), alarms.as_slice(), BLUE));
    }
    let n = rows.len();
    let mut chart = ChartBuilder::on(&panels[2])
        .margin(8)
        .x_label_area_size(24)
        .y_label_area_size(56)
        .caption("events", ("sans-serif", 16))
        .build_cartesian_2d(0..steps, 0f32..n as f32)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .disable_y_axis()
        .x_desc("step")
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    for (r, (name, flags, colour)) in rows.iter().enumerate() {
        let y0 = (n - 1 - r) as f32 + 0.15;
        let y1 = y0 + 0.7;
        chart
            .draw_series(
                flags
                    .iter()
                    .enumerate()
                    .filter(|(_, f)| **f)
                    .map(|(i, _)| Rectangle::new([(i, y0), (i + 1, y1)], colour.filled())),
            )
            .map_err(err)?
            .label(*name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], colour.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(err)?;
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// One method's value per deployment round.
#[derive(Clone, Debug)]
pub struct RoundSeries {
    pub method: String,
    /// `(round, value)`.
    pub points: Vec<(usize, f32)>,
}

/// Writes a line chart of a per-round metric (success rate, Normalized ROHE) for several methods.
pub fn plot_rounds(path: &Path, title: &str, y_label: &str, series: &[RoundSeries]) -> Result<()> {
    plot_lines(path, title, "round", y_label, series)
}

/// Writes a line chart of several series over an integer axis (rounds, epochs), each point
/// marked; the y axis starts at 0 (or at the lowest value when it is negative).
///
/// The key sits in a strip right of the chart, as wide as its longest label, not over it: with
/// five methods the lines run through every corner. Where series meet (round 1 is one
/// deployment for every method, and methods tie), each earlier series is drawn wider under the
/// later ones, so every colour shows as a band around the point; on axes of more than
/// `BANDED_UP_TO` points (training epochs) the wide markers would run together, so all lines
/// stay thin there.
pub fn plot_lines(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[RoundSeries],
) -> Result<()> {
    register_font();
    let rounds = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).max().unwrap_or(1).max(1);
    let values = || series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).filter(|v| v.is_finite());
    let top = values().fold(0.0f32, f32::max).max(1e-3);
    let bottom = values().fold(0.0f32, f32::min);
    let key_font = ("sans-serif", 15).into_font();
    let key_width = key_width(series, &key_font)?;
    let root = BitMapBackend::new(path, (LINES_WIDTH + key_width, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (plot_area, key_area) = root.split_horizontally(LINES_WIDTH);
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(12)
        .caption(title, ("sans-serif", 20))
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0..rounds, bottom * 1.1..top * 1.1)
        .map_err(err)?;
    chart.configure_mesh().x_desc(x_label).y_desc(y_label).x_labels(rounds + 1).draw().map_err(err)?;
    let under = |i: usize| if rounds <= BANDED_UP_TO { (series.len() - 1 - i) as u32 } else { 0 };
    for (i, s) in series.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let line = colour.stroke_width(2 + under(i));
        chart.draw_series(LineSeries::new(s.points.iter().copied(), line)).map_err(err)?;
        let radius = 4 + 2 * under(i) as i32;
        chart.draw_series(s.points.iter().map(|p| Circle::new(*p, radius, colour.filled()))).map_err(err)?;
        let y = 48 + 24 * i as i32;
        key_area.draw(&PathElement::new([(4, y), (28, y)], colour.stroke_width(4))).map_err(err)?;
        key_area.draw(&Text::new(s.method.clone(), (KEY_TEXT_X, y - 8), key_font.clone())).map_err(err)?;
    }
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The width of `plot_lines`'s chart, in pixels.
const LINES_WIDTH: u32 = 800;
/// Where the key's labels start, right of their line samples, in pixels.
const KEY_TEXT_X: i32 = 36;
/// The longest axis (in points) on which `plot_lines` draws tied series as bands.
const BANDED_UP_TO: usize = 12;

/// The key strip's width: its longest label, measured in the font it is drawn in, and a margin.
fn key_width(series: &[RoundSeries], font: &FontDesc) -> Result<u32> {
    let mut widest = 0;
    for s in series {
        widest = widest.max(font.box_size(&s.method).map_err(err)?.0);
    }
    Ok(KEY_TEXT_X as u32 + widest + 12)
}

/// Writes a horizontal bar chart: one bar per label (a missing value draws no bar).
pub fn plot_bars(path: &Path, title: &str, x_label: &str, bars: &[(String, Option<f32>)]) -> Result<()> {
    plot_bars_with_intervals(path, title, x_label, bars, &[])
}

/// [`plot_bars`] with a whisker over each bar from `intervals[i]`'s `(lo, hi)` where given (a
/// bootstrap interval, say); a missing or `None` entry draws none.
pub fn plot_bars_with_intervals(
    path: &Path,
    title: &str,
    x_label: &str,
    bars: &[(String, Option<f32>)],
    intervals: &[Option<(f32, f32)>],
) -> Result<()> {
    register_font();
    let whisker = |i: usize| intervals.get(i).copied().flatten();
    let highest = (0..bars.len()).filter_map(|i| whisker(i).map(|w| w.1)).fold(0.0f32, f32::max);
    let top = bars.iter().filter_map(|b| b.1).fold(highest, f32::max).max(1e-3);
    let n = bars.len().max(1);
    let root = BitMapBackend::new(path, (900, 60 + 34 * n as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(12)
        .caption(title, ("sans-serif", 20))
        .x_label_area_size(36)
        .y_label_area_size(280)
        .build_cartesian_2d(0f32..top * 1.15, (0..n).into_segmented())
        .map_err(err)?;
    let names: Vec<String> = bars.iter().map(|b| b.0.clone()).collect();
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_labels(n)
        .y_label_formatter(&|v| match v {
            SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
            _ => String::new(),
        })
        .draw()
        .map_err(err)?;
    chart
        .draw_series(bars.iter().enumerate().filter_map(|(i, (_, v))| {
            let v = (*v)?;
            let colour = Palette99::pick(i).to_rgba();
            let mut bar = Rectangle::new(
                [(0.0, SegmentValue::Exact(i)), (v, SegmentValue::Exact(i + 1))],
                colour.filled(),
            );
            bar.set_margin(4, 4, 0, 0);
            Some(bar)
        }))
        .map_err(err)?;
    let whiskers: Vec<(usize, (f32, f32))> = (0..bars.len()).filter_map(|i| Some((i, whisker(i)?))).collect();
    chart
        .draw_series(whiskers.iter().map(|&(i, (lo, hi))| {
            let y = SegmentValue::CenterOf(i);
            PathElement::new(vec![(lo, y.clone()), (hi, y)], BLACK.stroke_width(2))
        }))
        .map_err(err)?;
    chart
        .draw_series(whiskers.iter().flat_map(|&(i, (lo, hi))| {
            [lo, hi].map(|x| Circle::new((x, SegmentValue::CenterOf(i)), 3, BLACK.filled()))
        }))
        .map_err(err)?;
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The training curves of a [`crate::train::TrainReport`] into `dir`: the world model's
/// imagination and reconstruction errors and its policy NLL per epoch, and the classifier's
/// accuracies per epoch. Returns the files written.
pub fn plot_training(dir: &Path, report: &crate::train::TrainReport) -> Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let series = |name: &str, points: Vec<(usize, f32)>| RoundSeries { method: name.into(), points };
    let w = &report.world_model;
    let val = |f: fn(&crate::train::WorldLosses) -> f64| -> Vec<(usize, f32)> {
        w.iter().filter_map(|e| e.val.as_ref().map(|v| (e.epoch + 1, f(v) as f32))).collect()
    };
    let mut out = Vec::new();
    let mut plot = |file: &str, title: &str, y: &str, lines: &[RoundSeries]| -> Result<()> {
        let path = dir.join(file);
        plot_lines(&path, title, "epoch", y, lines)?;
        out.push(path);
        Ok(())
    };
    if !w.is_empty() {
        let train = |f: fn(&crate::train::WorldLosses) -> f64| -> Vec<(usize, f32)> {
            w.iter().map(|e| (e.epoch + 1, f(&e.train) as f32)).collect()
        };
        plot(
            "world_model_errors.png",
            "world model: latent prediction errors",
            "mean squared error",
            &[
                series("train mse (posterior z)", train(|t| t.dynamics_mse)),
                series("val mse (posterior z)", val(|v| v.dynamics_mse)),
                series("val prior-rollout mse (imagination)", val(|v| v.prior_rollout_mse)),
                series("val prior-rollout median (typical window)", val(|v| v.prior_rollout_median)),
            ],
        )?;
        plot(
            "world_model_policy_nll.png",
            "world model: policy NLL",
            "negative log-likelihood",
            &[series("train", train(|t| t.policy_nll)), series("val", val(|v| v.policy_nll))],
        )?;
    }
    let c = &report.classifier;
    if !c.is_empty() {
        let cval = |f: fn(&crate::train::ClassifierVal) -> f64| -> Vec<(usize, f32)> {
            c.iter().filter_map(|e| e.val.as_ref().map(|v| (e.epoch + 1, f(v) as f32))).collect()
        };
        plot(
            "classifier_accuracy.png",
            "failure classifier",
            "fraction",
            &[
                series(
                    "train accuracy (balanced samples)",
                    c.iter().map(|e| (e.epoch + 1, e.train.accuracy as f32)).collect(),
                ),
                series("val balanced accuracy", cval(|v| v.balanced_accuracy)),
                series("val class-1 recall", cval(|v| v.recall[1])),
                series("val class-1 IOU", cval(|v| v.pre_intervention_iou)),
            ],
        )?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_size(path: &Path) -> (u32, u32) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        (w, h)
    }

    #[test]
    fn episode_plot_writes_a_png() {
        let dir = std::env::temp_dir().join(format!("foresight-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let n = 120;
        let t = EpisodeTimeline {
            title: "episode".into(),
            ood_score: (0..n).map(|i| (i > 10).then_some(i as f32 / 1000.0)).collect(),
            ood_threshold: 0.06,
            failure_score: (0..n).map(|i| (i > 10).then_some((i % 40) as f32 / 40.0)).collect(),
            failure_threshold: 0.6,
            alarms: (0..n).map(|i| (60..80).contains(&i)).collect(),
            human_failure: (0..n).map(|i| (65..80).contains(&i)).collect(),
            human_control: (0..n).map(|i| (80..100).contains(&i)).collect(),
            other_alarms: Some(("OOD only".into(), (0..n).map(|i| i > 100).collect())),
        };
        let path = dir.join("episode.png");
        plot_episode(&path, &t).unwrap();
        assert_eq!(png_size(&path), (1200, 720));
        let path = dir.join("rounds.png");
        let s = RoundSeries { method: "ours".into(), points: vec![(0, 0.4), (1, 0.6), (2, 0.8)] };
        plot_rounds(&path, "success", "rate", &[s]).unwrap();
        let (width, height) = png_size(&path);
        // The key beside the chart is as wide as its label and a margin.
        assert!(width > LINES_WIDTH + KEY_TEXT_X as u32 && width < LINES_WIDTH + 120, "{width}");
        assert_eq!(height, 500);
        let long =
            RoundSeries { method: "ThriftyDAgger, same watch".into(), points: vec![(1, 0.5), (2, 0.6)] };
        plot_rounds(&path, "success", "rate", &[long]).unwrap();
        assert!(png_size(&path).0 > width + 100, "a longer label widens the key");
        let path = dir.join("bars.png");
        plot_bars(&path, "IOU", "IOU", &[("a".into(), Some(0.3)), ("b".into(), None)]).unwrap();
        assert_eq!(png_size(&path), (900, 128));
        let bars = [("a".into(), Some(0.3)), ("b".into(), Some(0.2)), ("c".into(), None)];
        plot_bars_with_intervals(&path, "IOU", "IOU", &bars, &[Some((0.2, 0.4)), None]).unwrap();
        assert_eq!(png_size(&path), (900, 162));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
