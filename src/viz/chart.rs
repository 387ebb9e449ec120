//! The report's charts, drawn with plotters into SVG: the training loss terms over the optimizer
//! steps (log scale, labelled axes, a legend), and AbsRel per condition as grouped horizontal bars
//! (one bar per model or setting). SVG text is laid out by the viewer, so no font files are read.

use crate::error::{Error, Result};
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::prelude::*;
use std::ops::Range;

/// One named line or bar group: (x, y) points for a line chart, one value per category for bars.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Drawn as a dashed black line on top of the others (a sum of the other series, say).
    pub dashed: bool,
}

/// A tick label of a log axis: 3 significant digits between 0.01 and 1000, else a power of ten.
fn log_tick(v: f64) -> String {
    if (0.01..1000.0).contains(&v) {
        let digits = (2 - v.log10().floor() as i32).max(0) as usize;
        let s = format!("{v:.digits$}");
        match s.contains('.') {
            true => s.trim_end_matches('0').trim_end_matches('.').to_string(),
            false => s,
        }
    } else {
        format!("{v:.0e}")
    }
}

/// Width of the legend column beside a chart, in pixels, for these names (13 px text).
fn legend_width<'a>(names: impl Iterator<Item = &'a str>) -> u32 {
    50 + 7 * names.map(str::len).max().unwrap_or(0) as u32
}

/// Colour-blind-safe colours (Okabe and Ito), in series order.
const COLOURS: [RGBColor; 6] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
];

/// The category axis of the bar chart: `n` rows centred on 0, 1, ..., n - 1, a tick at each
/// centre (plotters' numeric axes choose round tick values of their own).
struct Rows(usize);

impl Ranged for Rows {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let r = self.range();
        let t = (value - r.start) / (r.end - r.start);
        limit.0 + ((limit.1 - limit.0) as f64 * t).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, _hint: H) -> Vec<f64> {
        (0..self.0).map(|i| i as f64).collect()
    }

    fn range(&self) -> Range<f64> {
        -0.5..self.0 as f64 - 0.5
    }
}

/// How a legend entry shows its series.
enum Swatch {
    Line { dashed: bool },
    Bar,
}

/// The legend, in the margin to the right of the plotting area (plotters' own series labels are
/// clipped to the plotting area): one swatch and name per entry.
fn draw_legend<DB: DrawingBackend, X: Ranged, Y: Ranged>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    chart: &ChartContext<DB, Cartesian2d<X, Y>>,
    entries: &[(String, RGBColor, Swatch)],
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (px, py) = chart.plotting_area().get_base_pixel();
    let (pw, _) = chart.plotting_area().dim_in_pixel();
    let (x, y0) = (px + pw as i32 + 18, py + 6);
    for (i, (name, c, swatch)) in entries.iter().enumerate() {
        let y = y0 + 20 * i as i32;
        match swatch {
            Swatch::Bar => root.draw(&Rectangle::new([(x, y - 6), (x + 16, y + 6)], c.filled()))?,
            Swatch::Line { dashed: false } => root.draw(&PathElement::new(
                vec![(x, y), (x + 22, y)],
                c.stroke_width(2),
            ))?,
            Swatch::Line { dashed: true } => {
                for k in 0..3 {
                    let a = x + 9 * k;
                    root.draw(&PathElement::new(
                        vec![(a, y), (a + 5, y)],
                        c.stroke_width(2),
                    ))?;
                }
            }
        }
        root.draw(&Text::new(
            name.clone(),
            (x + 28, y - 7),
            ("sans-serif", 13).into_font(),
        ))?;
    }
    Ok(())
}

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

fn chart_error(chart: &str) -> impl Fn(String) -> Error + '_ {
    move |e| Error::Eval(format!("cannot draw the {chart} chart: {e}"))
}

/// Loss terms over steps as an SVG line chart with a log-scaled y axis. Series whose values are
/// all zero (a term that is switched off) are left out, and non-positive values are not drawn on
/// the log axis. `title` is the caption.
pub fn loss_chart(title: &str, terms: &[Series]) -> Result<String> {
    let err = chart_error("loss");
    let shown: Vec<&Series> = terms
        .iter()
        .filter(|s| s.points.iter().any(|&(_, y)| y > 0.0 && y.is_finite()))
        .collect();
    let ys = || {
        shown
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .filter(|y| *y > 0.0 && y.is_finite())
    };
    let (lo, hi) = ys().fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    let (lo, hi) = match lo <= hi {
        true => (lo / 1.5, hi * 1.5),
        false => (0.1, 10.0),
    };
    let xs = || shown.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let x0 = xs().fold(f64::MAX, f64::min).min(0.0);
    let x1 = xs().fold(f64::MIN, f64::max).max(x0 + 1.0);

    let legend = legend_width(shown.iter().map(|s| s.name.as_str()));
    let (width, height) = (640 + legend, 360);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .margin_right(12 + legend)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(x0..x1, (lo..hi).log_scale())
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("optimizer step")
            .x_label_formatter(&|v| match v.fract() == 0.0 {
                true => format!("{v:.0}"),
                false => String::new(),
            })
            .y_desc("loss (log scale)")
            .y_label_formatter(&|v| log_tick(*v))
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        let mut entries = Vec::new();
        // Solid series first, dashed ones on top of them.
        let order = shown
            .iter()
            .filter(|s| !s.dashed)
            .chain(shown.iter().filter(|s| s.dashed));
        for (i, s) in order.enumerate() {
            let c = match s.dashed {
                true => BLACK,
                false => colour(i),
            };
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|&(_, y)| y > 0.0 && y.is_finite())
                .collect();
            let drawn = match s.dashed {
                true => {
                    chart.draw_series(DashedLineSeries::new(pts.clone(), 6, 4, c.stroke_width(2)))
                }
                false => chart.draw_series(LineSeries::new(pts.clone(), c.stroke_width(2))),
            };
            drawn.map_err(|e| err(e.to_string()))?;
            entries.push((s.name.clone(), c, Swatch::Line { dashed: s.dashed }));
            // A lone point draws no line: mark every point when there are few.
            if pts.len() <= 20 {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(|e| err(e.to_string()))?;
            }
        }
        draw_legend(&root, &chart, &entries).map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}

/// Grouped horizontal bars: one row per category (top to bottom in the order given), one bar per
/// series in each row; `series[k].points[i].1` is series k's value for category i. `x_desc` names
/// the value axis.
pub fn grouped_bars(
    title: &str,
    x_desc: &str,
    categories: &[String],
    series: &[Series],
) -> Result<String> {
    let err = chart_error("bar");
    let n = categories.len();
    if n == 0 || series.is_empty() {
        return Err(err("there are no categories or no series".into()));
    }
    if let Some(s) = series.iter().find(|s| s.points.len() != n) {
        return Err(err(format!(
            "series {:?} has {} values for {n} categories",
            s.name,
            s.points.len()
        )));
    }
    let top = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .fold(0f64, f64::max);
    let top = if top > 0.0 { top * 1.12 } else { 1.0 };
    // Row i (from the top) is centred on y = n - 1 - i.
    let centre = |i: usize| (n - 1 - i) as f64;
    let longest = categories.iter().map(|c| c.len()).max().unwrap_or(1);
    let group = 0.8;
    let bar = group / series.len() as f64;

    let legend = legend_width(series.iter().map(|s| s.name.as_str()));
    let mut svg = String::new();
    {
        let height = 110 + 14 * n as u32 * (series.len() as u32).max(2);
        let width = 560 + 8 * longest as u32 + legend;
        let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .margin_right(12 + legend)
            .x_label_area_size(48)
            .y_label_area_size(24 + 8 * longest as u32)
            .build_cartesian_2d(0f64..top, Rows(n))
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .x_desc(x_desc)
            .x_label_formatter(&|v| format!("{v:.2}"))
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .y_label_formatter(&|v| {
                let row = n as f64 - 1.0 - v.round();
                categories
                    .get(row.max(0.0) as usize)
                    .cloned()
                    .unwrap_or_default()
            })
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        let mut entries = Vec::new();
        for (k, s) in series.iter().enumerate() {
            let c = colour(k);
            let rects = s.points.iter().enumerate().map(|(i, &(_, v))| {
                let y1 = centre(i) + group / 2.0 - k as f64 * bar;
                let v = if v.is_finite() { v.max(0.0) } else { 0.0 };
                Rectangle::new([(0.0, y1 - bar * 0.92), (v, y1)], c.filled())
            });
            chart.draw_series(rects).map_err(|e| err(e.to_string()))?;
            entries.push((s.name.clone(), c, Swatch::Bar));
        }
        draw_legend(&root, &chart, &entries).map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}
