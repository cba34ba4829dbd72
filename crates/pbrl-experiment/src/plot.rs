//! Learning curves as PNG: one plot per dataset, one line per (algorithm, label count) with
//! the mean over seeds and a ± std band. Drawn with plotters' bitmap backend; text needs a
//! TrueType font, found at the usual Debian path (`fonts-dejavu-core`) or `PBRL_FONT`.
use crate::plan::Plan;
use crate::report::scores_success;
use crate::runner::RunResult;
use crate::{Error, Result};
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

pub(crate) const COLOURS: &[RGBColor] = &[RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(255, 127, 14), RGBColor(148, 103, 189), RGBColor(140, 86, 75), RGBColor(227, 119, 194), RGBColor(127, 127, 127), RGBColor(188, 189, 34), RGBColor(23, 190, 207)];

/// Registers the font once per process.
pub(crate) fn font() -> Result<()> {
    static FONT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<PathBuf> = std::env::var_os("PBRL_FONT").map(PathBuf::from).into_iter().chain(FONT_PATHS.iter().map(PathBuf::from)).collect();
        let path = candidates.iter().find(|p| p.is_file()).ok_or_else(|| "no TrueType font found for the plots (install fonts-dejavu-core, or set PBRL_FONT to a .ttf)".to_string())?;
        let bytes: &'static [u8] = Box::leak(std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| format!("{}: not a usable TrueType font", path.display()))
    })
    .clone()
    .map_err(Error::Plot)
}

/// One line of a plot: the mean over seeds at each evaluated step, and the std.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// `PVO (1000 labels)`.
    pub label: String,
    /// (step, mean, std) at the steps every seed evaluated.
    pub points: Vec<(f64, f64, f64)>,
}

/// The curves of one dataset, in plan order (labels, then algorithm): mean and population
/// std over seeds at each step every seed evaluated, by a polars group-by over the points.
pub fn curves(plan: &Plan, runs: &[RunResult], dataset: &str, success: bool) -> Vec<Curve> {
    use pbrl_query::polars::prelude::*;
    let mut out = Vec::new();
    for &labels in &plan.labels {
        for a in &plan.algorithms {
            let group: Vec<&RunResult> = runs.iter().filter(|r| r.dataset == dataset && r.labels == labels && r.algorithm == a.name()).collect();
            if group.is_empty() {
                continue;
            }
            let (steps, ys): (Vec<u64>, Vec<f64>) = group.iter().flat_map(|r| r.curve.iter().map(|q| (q.step, if success { 100.0 * q.success } else { q.episode_return }))).unzip();
            let stats = df!("step" => steps, "y" => ys).and_then(|df| {
                df.lazy()
                    .group_by([col("step")])
                    .agg([col("y").mean().alias("mean"), col("y").std(0).alias("std"), len().cast(DataType::UInt64).alias("n")])
                    .filter(col("n").eq(lit(group.len() as u64)))
                    .sort(["step"], Default::default())
                    .collect()
            });
            let df = stats.expect("a group-by over fixed in-memory columns");
            let (st, m, s) = (pbrl_query::column_u64(&df, "step"), pbrl_query::column_f64(&df, "mean"), pbrl_query::column_f64(&df, "std"));
            let points = (0..df.height()).map(|i| (st[i].unwrap_or(0) as f64, m[i].unwrap_or(f64::NAN), s[i].unwrap_or(0.0))).collect();
            out.push(Curve { label: format!("{} ({labels} labels, {} seeds)", a.display(), group.len()), points });
        }
    }
    out
}

/// Draws `plots/DATASET.png` for every dataset with finished runs; returns the files.
pub fn draw_all(plan: &Plan, runs: &[RunResult], dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::Io(dir.to_path_buf(), e))?;
    let mut files = Vec::new();
    for d in &plan.datasets {
        let success = scores_success(&d.env);
        let cs = curves(plan, runs, &d.name, success);
        if cs.iter().all(|c| c.points.is_empty()) {
            continue;
        }
        let path = dir.join(format!("{}.png", d.name));
        draw(&path, &format!("{} ({})", d.name, d.env), if success { "success rate (%)" } else { "return" }, success, &cs)?;
        files.push(path);
    }
    Ok(files)
}

/// `plots/iqm.png`: each algorithm's IQM over the datasets with its 95 % interval, one row
/// each (the paper's Fig. 3 left); nothing when no algorithm has runs on every dataset.
pub fn draw_iqm(plan: &Plan, runs: &[RunResult], dir: &Path) -> Result<Option<PathBuf>> {
    let rows = crate::report::iqm_rows(plan, runs);
    if rows.is_empty() {
        return Ok(None);
    }
    font()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::Io(dir.to_path_buf(), e))?;
    let path = dir.join("iqm.png");
    let tmp = dir.join(".iqm.tmp.png");
    let n = rows.len();
    (|| -> std::result::Result<(), Box<dyn std::error::Error + '_>> {
        let root = BitMapBackend::new(&tmp, (860, 120 + 46 * n as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption("IQM of final success over datasets (95 % stratified-bootstrap CI)", ("sans-serif", 20))
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(170)
            .build_cartesian_2d(0.0..100.0, -0.5..(n as f64 - 0.5))?;
        let labels: Vec<String> = rows.iter().map(|r| r.label.clone()).collect();
        chart
            .configure_mesh()
            .x_desc("success rate (%)")
            .y_labels(n)
            .y_label_formatter(&|y| {
                let i = y.round();
                if (y - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() { labels[n - 1 - i as usize].clone() } else { String::new() }
            })
            .label_style(("sans-serif", 15))
            .light_line_style(RGBColor(240, 240, 240))
            .draw()?;
        for (i, r) in rows.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            let colour = COLOURS[i % COLOURS.len()];
            chart.draw_series(std::iter::once(Rectangle::new([(r.ci.lo, y - 0.3), (r.ci.hi, y + 0.3)], colour.mix(0.35).filled())))?;
            chart.draw_series(std::iter::once(PathElement::new(vec![(r.ci.point, y - 0.3), (r.ci.point, y + 0.3)], BLACK.stroke_width(3))))?;
        }
        root.present()?;
        Ok(())
    })()
    .map_err(|e| Error::Plot(format!("{}: {e}", path.display())))?;
    std::fs::rename(&tmp, &path).map_err(|e| Error::Io(path.clone(), e))?;
    Ok(Some(path))
}

/// One plot, written under a temporary name and renamed.
pub fn draw(path: &Path, title: &str, y_desc: &str, percent: bool, curves: &[Curve]) -> Result<()> {
    font()?;
    let tmp = path.with_file_name(format!(".{}.tmp.png", path.file_stem().and_then(|s| s.to_str()).unwrap_or("plot")));
    let plot_err = |e: String| Error::Plot(format!("{}: {e}", path.display()));
    let x_max = curves.iter().flat_map(|c| c.points.iter().map(|p| p.0)).fold(1.0, f64::max);
    let (mut y_lo, mut y_hi) = if percent { (0.0, 100.0) } else { (f64::INFINITY, f64::NEG_INFINITY) };
    if !percent {
        for p in curves.iter().flat_map(|c| &c.points) {
            y_lo = y_lo.min(p.1 - p.2);
            y_hi = y_hi.max(p.1 + p.2);
        }
        let pad = ((y_hi - y_lo) * 0.05).max(1e-6);
        (y_lo, y_hi) = (y_lo - pad, y_hi + pad);
    }
    (|| -> std::result::Result<(), Box<dyn std::error::Error + '_>> {
        let root = BitMapBackend::new(&tmp, (960, 540)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max * 1.02, y_lo..(if percent { 102.0 } else { y_hi }))?;
        chart
            .configure_mesh()
            .x_desc("gradient steps")
            .y_desc(y_desc)
            .label_style(("sans-serif", 15))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| if percent { format!("{y:.0}") } else { format!("{y:.1}") })
            .light_line_style(RGBColor(240, 240, 240))
            .draw()?;
        for (i, c) in curves.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            let clamp = |y: f64| if percent { y.clamp(0.0, 100.0) } else { y };
            let mut band: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, clamp(p.1 + p.2))).collect();
            band.extend(c.points.iter().rev().map(|p| (p.0, clamp(p.1 - p.2))));
            chart.draw_series(std::iter::once(Polygon::new(band, colour.mix(0.18))))?;
            chart
                .draw_series(LineSeries::new(c.points.iter().map(|p| (p.0, p.1)), colour.stroke_width(2)))?
                .label(c.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], colour.stroke_width(3)));
            chart.draw_series(c.points.iter().map(|p| Circle::new((p.0, p.1), 3, colour.filled())))?;
        }
        chart.configure_series_labels().label_font(("sans-serif", 15)).background_style(WHITE.mix(0.85)).border_style(BLACK).position(SeriesLabelPosition::UpperLeft).draw()?;
        root.present()?;
        Ok(())
    })()
    .map_err(|e| plot_err(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::Io(path.to_path_buf(), e))
}
