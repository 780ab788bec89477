//! Plots of finished runs, with `plotters`: PNG and SVG, text in the
//! DejaVu Sans font the crate carries (`assets/fonts/`), so no system font
//! is needed.

use std::path::{Path, PathBuf};

use mm_core::{AggregateMetrics, MeanStd};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{ConfigError, Result};

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid font, checked by the tests.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One method's learning curves over seeds: per evaluation point, the
/// training episodes (mean over seeds) and each seed's TCR and share of
/// goals reached, percent.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveSeries {
    /// The method.
    pub method: String,
    /// Its colour (an index into the palette; the same for a method in
    /// every plot of a report).
    pub color: usize,
    /// Training episodes at each point (mean over seeds).
    pub episodes: Vec<f64>,
    /// Seconds of training (wall, not counting the curve's evaluations)
    /// at each point, mean over seeds; `None` when a seed's run kept no
    /// clock (runs before 2026-12-24).
    pub wall_s: Option<Vec<f64>>,
    /// The same in CPU seconds.
    pub cpu_s: Option<Vec<f64>>,
    /// TCR of each seed at each point.
    pub tcr: Vec<Vec<f64>>,
    /// Goals reached of each seed at each point.
    pub goals: Vec<Vec<f64>>,
}

/// One method's final evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct BarGroup {
    /// The method.
    pub method: String,
    /// Its colour (an index into the palette).
    pub color: usize,
    /// Its metrics across seeds.
    pub metrics: AggregateMetrics,
}

type Drawn = std::result::Result<(), Box<dyn std::error::Error>>;

/// One metric of a results row.
type Pick = fn(&AggregateMetrics) -> MeanStd;

/// The palette: Okabe-Ito's colour-blind-safe colours first, in the
/// order that gives the full method blue and N^2M^2 vermillion (see
/// `method_color` in `results.rs`), then darker companions.
fn color(i: usize) -> RGBColor {
    const C: [RGBColor; 16] = [
        RGBColor(0, 114, 178),
        RGBColor(0, 158, 115),
        RGBColor(204, 121, 167),
        RGBColor(230, 159, 0),
        RGBColor(86, 180, 233),
        RGBColor(0, 90, 60),
        RGBColor(120, 60, 160),
        RGBColor(213, 94, 0),
        RGBColor(140, 86, 75),
        RGBColor(150, 150, 0),
        RGBColor(0, 128, 128),
        RGBColor(230, 120, 160),
        RGBColor(40, 40, 120),
        RGBColor(120, 120, 120),
        RGBColor(30, 30, 30),
        RGBColor(240, 228, 66),
    ];
    C[i % C.len()]
}

fn plot_error(path: &Path, e: &dyn std::fmt::Display) -> ConfigError {
    ConfigError::Run {
        dir: path.to_owned(),
        message: format!("cannot draw the plot: {e}"),
    }
}

/// Draws `<stem>.png` and `<stem>.svg` (each into a temporary file renamed
/// into place) and returns their paths.
macro_rules! png_and_svg {
    ($stem:expr, $size:expr, |$root:ident| $draw:expr) => {{
        register_font();
        let stem: &Path = $stem;
        let mut written = Vec::new();
        if let Some(dir) = stem.parent() {
            std::fs::create_dir_all(dir).map_err(|source| ConfigError::Read {
                path: dir.to_owned(),
                source,
            })?;
        }
        for ext in ["png", "svg"] {
            let path = stem.with_extension(ext);
            let tmp = stem.with_extension(format!("tmp.{ext}"));
            let drawn: Drawn = if ext == "png" {
                let $root = BitMapBackend::new(&tmp, $size).into_drawing_area();
                $draw
            } else {
                let $root = SVGBackend::new(&tmp, $size).into_drawing_area();
                $draw
            };
            drawn.map_err(|e| plot_error(&path, &e))?;
            std::fs::rename(&tmp, &path).map_err(|source| ConfigError::Read {
                path: path.clone(),
                source,
            })?;
            written.push(path);
        }
        Ok(written)
    }};
}

/// Paper Fig. 4: TCR (left) and the share of the task's goals reached
/// (right) against training episodes, one line per method (mean over
/// seeds) in a band of one standard deviation; `<stem>.png|svg`.
pub fn curves(stem: &Path, scene: &str, series: &[CurveSeries]) -> Result<Vec<PathBuf>> {
    let panels = [
        Panel {
            x_desc: "training episodes".into(),
            x: |s| Some(&s.episodes),
            y_desc: "TCR (%)",
            y: |s| &s.tcr,
        },
        Panel {
            x_desc: "training episodes".into(),
            x: |s| Some(&s.episodes),
            y_desc: "goals reached (%)",
            y: |s| &s.goals,
        },
    ];
    let title = format!("{scene}: evaluations during training (mean over seeds, band: ± 1 std)");
    png_and_svg!(stem, (1400, 560), |root| draw_curves(
        &root, &title, series, &panels
    ))
}

/// Learning against time: TCR against training wall time (left) and
/// training CPU time (right), the curve's own evaluations not counted, in
/// hours (minutes when every clock stays under two hours), one line per
/// method (mean over seeds) in a band of one standard deviation;
/// `<stem>.png|svg`. A method whose runs kept no clock is left out of a
/// panel (see [`CurveSeries::wall_s`]); `None` when no method has one.
pub fn curves_in_time(
    stem: &Path,
    scene: &str,
    series: &[CurveSeries],
) -> Result<Option<Vec<PathBuf>>> {
    let longest = series
        .iter()
        .flat_map(|s| [&s.wall_s, &s.cpu_s])
        .flatten()
        .flatten()
        .copied()
        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))));
    let Some(longest) = longest else {
        return Ok(None);
    };
    let (unit, per) = if longest >= 7200.0 {
        ("h", 3600.0)
    } else {
        ("min", 60.0)
    };
    let in_unit = |v: &Option<Vec<f64>>| v.as_ref().map(|v| v.iter().map(|x| x / per).collect());
    let scaled: Vec<CurveSeries> = series
        .iter()
        .map(|s| CurveSeries {
            wall_s: in_unit(&s.wall_s),
            cpu_s: in_unit(&s.cpu_s),
            ..s.clone()
        })
        .collect();
    let panels = [
        Panel {
            x_desc: format!("training wall time ({unit})"),
            x: |s| s.wall_s.as_ref(),
            y_desc: "TCR (%)",
            y: |s| &s.tcr,
        },
        Panel {
            x_desc: format!("training CPU time ({unit})"),
            x: |s| s.cpu_s.as_ref(),
            y_desc: "TCR (%)",
            y: |s| &s.tcr,
        },
    ];
    let series = &scaled;
    let title = format!(
        "{scene}: learning against time (curve evaluations not counted; mean over seeds, band: ± 1 std)"
    );
    let files = png_and_svg!(stem, (1400, 560), |root| draw_curves(
        &root, &title, series, &panels
    ));
    files.map(Some)
}

/// One panel of a curves figure: what its axes show of each series.
struct Panel {
    x_desc: String,
    x: fn(&CurveSeries) -> Option<&Vec<f64>>,
    y_desc: &'static str,
    y: fn(&CurveSeries) -> &Vec<Vec<f64>>,
}

/// The four metrics of the final evaluation as horizontal bars, one per
/// method, with the standard deviation over seeds as a whisker;
/// `<stem>.png|svg`.
pub fn bars(stem: &Path, title: &str, groups: &[BarGroup]) -> Result<Vec<PathBuf>> {
    let height = (120 + 40 * groups.len().max(1) as u32).max(300);
    png_and_svg!(stem, (1600, height), |root| draw_bars(&root, title, groups))
}

fn band(values: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut mean = Vec::with_capacity(values.len());
    let mut lo = Vec::with_capacity(values.len());
    let mut hi = Vec::with_capacity(values.len());
    for v in values {
        let m = MeanStd::of(v.iter().copied());
        mean.push(m.mean);
        lo.push((m.mean - m.std).max(0.0));
        hi.push((m.mean + m.std).min(100.0));
    }
    (mean, lo, hi)
}

fn draw_curves<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    series: &[CurveSeries],
    panels: &[Panel],
) -> Drawn
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let areas = root.split_evenly((1, panels.len()));
    for (area, panel) in areas.iter().zip(panels) {
        let shown: Vec<(&CurveSeries, &Vec<f64>)> = series
            .iter()
            .filter_map(|s| (panel.x)(s).map(|x| (s, x)))
            .collect();
        let x_max = shown
            .iter()
            .flat_map(|(_, x)| x.iter().copied())
            .fold(0.0_f64, f64::max);
        let x_max = if x_max > 0.0 { x_max } else { 1.0 };
        let y_max = shown
            .iter()
            .flat_map(|(s, _)| (panel.y)(s).iter().flatten().copied())
            .fold(0.0_f64, f64::max);
        let y_max = (y_max * 1.15).clamp(10.0, 100.0);
        // Whole numbers on a long axis, tenths on a short one.
        let decimals = if x_max >= 20.0 { 0 } else { 1 };
        let mut chart = ChartBuilder::on(area)
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..x_max * 1.02, 0.0..y_max)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE.mix(0.0))
            .x_desc(&panel.x_desc)
            .y_desc(panel.y_desc)
            .x_label_formatter(&|x| format!("{x:.decimals$}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()?;
        for (s, x) in shown {
            let c = color(s.color);
            let (mean, lo, hi) = band((panel.y)(s));
            let mut outline: Vec<(f64, f64)> = x.iter().copied().zip(hi).collect();
            outline.extend(x.iter().copied().zip(lo).rev());
            chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.18).filled())))?;
            let line: Vec<(f64, f64)> = x.iter().copied().zip(mean).collect();
            chart
                .draw_series(LineSeries::new(line.clone(), c.stroke_width(3)))?
                .label(s.method.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(3))
                });
            chart.draw_series(line.into_iter().map(|p| Circle::new(p, 4, c.filled())))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn draw_bars<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    groups: &[BarGroup],
) -> Drawn
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!("{title} (mean over seeds, whisker: ± 1 std)"),
        ("sans-serif", 22),
    )?;
    let n = groups.len() as i32;
    let names: Vec<String> = groups.iter().map(|g| g.method.clone()).collect();
    let panels = root.split_evenly((1, 4));
    let metrics: [(&str, Pick); 4] = [
        ("AIKF (IK failures / episode)", |m| m.aikf),
        ("ABC (collisions / episode)", |m| m.abc),
        ("TCR (%)", |m| m.tcr),
        ("PSR (%)", |m| m.psr),
    ];
    for (k, (area, (label, pick))) in panels.iter().zip(metrics).enumerate() {
        let x_max = groups
            .iter()
            .map(|g| {
                let m = pick(&g.metrics);
                m.mean + m.std
            })
            .fold(0.0_f64, f64::max);
        let x_max = if k >= 2 {
            112.0
        } else {
            (x_max * 1.18).max(1.0)
        };
        // One unit of the vertical axis per method, the first on top:
        // method `i` is centred at `n - 1 - i`.
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(if k == 0 { 150 } else { 8 })
            .build_cartesian_2d(0.0..x_max, -0.5..(f64::from(n) - 0.5))?;
        let names = names.clone();
        chart
            .configure_mesh()
            .disable_y_mesh()
            .light_line_style(WHITE.mix(0.0))
            .x_desc(label)
            .x_labels(8)
            .x_label_formatter(&|x| {
                if x_max < 5.0 {
                    format!("{x:.1}")
                } else {
                    format!("{x:.0}")
                }
            })
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 16))
            .y_labels(groups.len().max(1) * 2 + 1)
            .y_label_formatter(&move |v: &f64| {
                let i = v.round();
                if k != 0 || (v - i).abs() > 1e-6 || i < 0.0 || i >= f64::from(n) {
                    return String::new();
                }
                names
                    .get((f64::from(n) - 1.0 - i) as usize)
                    .cloned()
                    .unwrap_or_default()
            })
            .draw()?;
        for (i, g) in groups.iter().enumerate() {
            let m = pick(&g.metrics);
            let y = f64::from(n - 1 - i as i32);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(0.0, y - 0.34), (m.mean, y + 0.34)],
                color(g.color).mix(0.85).filled(),
            )))?;
            let (lo, hi) = ((m.mean - m.std).max(0.0), m.mean + m.std);
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(lo, y), (hi, y)],
                BLACK.stroke_width(2),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{:.1}", m.mean),
                (hi + x_max * 0.01, y),
                ("sans-serif", 14),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mm_core::MeanStd;

    fn agg(tcr: f64) -> AggregateMetrics {
        let m = |mean| MeanStd { mean, std: 1.0 };
        AggregateMetrics {
            seeds: 3,
            episodes: 300,
            aikf: m(5.0),
            abc: m(2.0),
            tcr: m(tcr),
            psr: m(tcr / 2.0),
            mean_return: m(-10.0),
        }
    }

    #[test]
    fn the_font_parses() {
        assert!(plotters::style::register_font("check", FontStyle::Normal, FONT).is_ok());
    }

    #[test]
    fn plots_are_written_as_png_and_svg() {
        let dir = tempfile::tempdir().expect("tempdir");
        let series = vec![CurveSeries {
            method: "ours".into(),
            color: 0,
            episodes: vec![10.0, 20.0, 30.0],
            wall_s: Some(vec![360.0, 720.0, 1260.0]),
            cpu_s: None,
            tcr: vec![vec![0.0, 2.0], vec![5.0, 9.0], vec![20.0, 30.0]],
            goals: vec![vec![10.0, 12.0], vec![30.0, 40.0], vec![50.0, 60.0]],
        }];
        let mut files = curves(&dir.path().join("curves-x"), "x", &series).expect("curves");
        let timed = curves_in_time(&dir.path().join("time-x"), "x", &series).expect("time");
        files.extend(timed.expect("a series with a clock is drawn"));
        let mut untimed = series.clone();
        untimed[0].wall_s = None;
        let none = curves_in_time(&dir.path().join("none-x"), "x", &untimed).expect("none");
        assert!(none.is_none(), "no clock, no figure");
        let bars_files = bars(
            &dir.path().join("metrics-x"),
            "x",
            &[
                BarGroup {
                    method: "ours".into(),
                    color: 0,
                    metrics: agg(40.0),
                },
                BarGroup {
                    method: "n2m2".into(),
                    color: 7,
                    metrics: agg(20.0),
                },
            ],
        )
        .expect("bars");
        for f in files.iter().chain(&bars_files) {
            let bytes = std::fs::read(f).expect("read plot");
            assert!(
                bytes.len() > 2_000,
                "{} is {} bytes",
                f.display(),
                bytes.len()
            );
        }
        let png = std::fs::read(&files[0]).expect("png");
        assert_eq!(&png[1..4], b"PNG");
        let time_svg = std::fs::read_to_string(&files[3]).expect("time svg");
        assert!(time_svg.contains("training wall time (min)") && time_svg.contains("ours"));
        let svg = std::fs::read_to_string(&bars_files[1]).expect("svg");
        assert!(svg.contains("<svg") && svg.contains("n2m2") && svg.contains("TCR"));
        // Nothing temporary is left behind.
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .expect("ls")
            .map(|e| e.expect("entry").file_name())
            .filter(|n| n.to_string_lossy().contains("tmp"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }
}
