//! The demo's report: `report.md` and a self-contained `report.html` (images beside it under
//! `img/`) with, per shown sample, the six input views, the predicted depth (turbo) and the error
//! maps; the training loss curve; and the robustness tables in the layout of the paper's Table 2,
//! the untrained model beside the trained one.

use super::protocol::{markdown_table, SuiteReport, SuiteRow};
use crate::data::io::{save_image, write_atomic};
use crate::error::Result;
use image::{Rgb, RgbImage};
use std::path::Path;

/// One shown sample: rows of six images each (inputs, depth, error), with row captions.
pub struct Grid {
    pub title: String,
    pub rows: Vec<(String, Vec<RgbImage>)>,
}

/// Six images side by side per row, 4-pixel gaps.
pub fn mosaic(rows: &[(String, Vec<RgbImage>)]) -> RgbImage {
    let (w, h) = rows[0].1[0].dimensions();
    let gap = 4;
    let cols = rows.iter().map(|r| r.1.len()).max().unwrap_or(1) as u32;
    let mut out = RgbImage::from_pixel(
        cols * (w + gap) - gap,
        rows.len() as u32 * (h + gap) - gap,
        Rgb([255, 255, 255]),
    );
    for (r, (_, imgs)) in rows.iter().enumerate() {
        for (c, img) in imgs.iter().enumerate() {
            image::imageops::overlay(
                &mut out,
                img,
                (c as u32 * (w + gap)) as i64,
                (r as u32 * (h + gap)) as i64,
            );
        }
    }
    out
}

/// |pred - gt| / gt where gt is valid, in turbo over [0, max_rel]; black where no ground truth.
pub fn error_map(pred: &[f32], gt: &[f32], w: usize, h: usize, max_rel: f32) -> RgbImage {
    let mut img = RgbImage::new(w as u32, h as u32);
    for (i, (p, g)) in pred.iter().zip(gt).enumerate() {
        let c = if *g > 0.0 {
            crate::viz::turbo(((p - g).abs() / g / max_rel).clamp(0.0, 1.0))
        } else {
            [0, 0, 0]
        };
        img.put_pixel((i % w) as u32, (i / w) as u32, Rgb(c));
    }
    img
}

/// The loss curve as an SVG polyline (log-scaled values), for the HTML report.
pub fn loss_svg(losses: &[f32]) -> String {
    let (w, h, pad) = (640.0, 240.0, 36.0);
    let vals: Vec<f64> = losses.iter().map(|&l| (l.max(1e-6) as f64).ln()).collect();
    let (lo, hi) = vals
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let span = (hi - lo).max(1e-9);
    let n = vals.len().max(2) as f64 - 1.0;
    let pts: Vec<String> = vals
        .iter()
        .enumerate()
        .map(|(i, v)| {
            format!(
                "{:.1},{:.1}",
                pad + (w - 2.0 * pad) * i as f64 / n,
                h - pad - (h - 2.0 * pad) * (v - lo) / span
            )
        })
        .collect();
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\"><rect width=\"100%\" height=\"100%\" fill=\"white\"/>\
         <line x1=\"{pad}\" y1=\"{b}\" x2=\"{r}\" y2=\"{b}\" stroke=\"black\"/><line x1=\"{pad}\" y1=\"{pad}\" x2=\"{pad}\" y2=\"{b}\" stroke=\"black\"/>\
         <polyline fill=\"none\" stroke=\"#1f77b4\" stroke-width=\"1.5\" points=\"{}\"/>\
         <text x=\"{pad}\" y=\"20\" font-size=\"12\">training SILog (log scale): {:.3} -> {:.3}</text>\
         <text x=\"{r}\" y=\"{t}\" font-size=\"11\" text-anchor=\"end\">step {}</text></svg>",
        pts.join(" "),
        losses.first().copied().unwrap_or(0.0),
        losses.last().copied().unwrap_or(0.0),
        losses.len(),
        b = h - pad,
        r = w - pad,
        t = h - 8.0,
    )
}

/// The same curve as a PNG, for the Markdown report.
pub fn loss_png(losses: &[f32]) -> RgbImage {
    let (w, h, pad) = (640u32, 240u32, 36u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    for x in pad..w - pad {
        img.put_pixel(x, h - pad, Rgb([0, 0, 0]));
    }
    for y in pad..h - pad {
        img.put_pixel(pad, y, Rgb([0, 0, 0]));
    }
    let vals: Vec<f64> = losses.iter().map(|&l| (l.max(1e-6) as f64).ln()).collect();
    let (lo, hi) = vals
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let span = (hi - lo).max(1e-9);
    let n = vals.len().max(2) as f64 - 1.0;
    let to_px = |i: usize, v: f64| {
        (
            (pad as f64 + (w - 2 * pad) as f64 * i as f64 / n),
            (h - pad) as f64 - (h - 2 * pad) as f64 * (v - lo) / span,
        )
    };
    for i in 1..vals.len() {
        let (x0, y0) = to_px(i - 1, vals[i - 1]);
        let (x1, y1) = to_px(i, vals[i]);
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            if x >= 0.0 && y >= 0.0 && (x as u32) < w && (y as u32) < h {
                img.put_pixel(x as u32, y as u32, Rgb([31, 119, 180]));
            }
        }
    }
    img
}

/// The side-by-side table: AbsRel / a1 / DEE of each model and setting per condition.
pub fn comparison_table(columns: &[(&str, &SuiteReport)]) -> String {
    let mut s = String::from("| Condition |");
    for (name, _) in columns {
        s.push_str(&format!(" {name} AbsRel | {name} a1 |"));
    }
    s.push_str("\n|---|");
    s.push_str(&"---|---|".repeat(columns.len()));
    s.push('\n');
    let first = &columns[0].1.rows;
    for (i, row) in first.iter().enumerate() {
        s.push_str(&format!("| {} |", label(row)));
        for (_, rep) in columns {
            match rep.rows.get(i) {
                Some(r) => s.push_str(&format!(
                    " {:.3} | {:.3} |",
                    r.metrics.abs_rel, r.metrics.a1
                )),
                None => s.push_str(" - | - |"),
            }
        }
        s.push('\n');
    }
    s
}

fn label(r: &SuiteRow) -> String {
    match r.severity {
        Some(sev) => format!("{} (s{sev})", r.condition),
        None => r.condition.clone(),
    }
}

/// Everything the report shows.
pub struct Report<'a> {
    pub title: String,
    pub summary: Vec<(String, String)>,
    pub grids: Vec<Grid>,
    pub losses: &'a [f32],
    /// (heading, table report): the Table 2 layouts.
    pub tables: Vec<(String, &'a SuiteReport)>,
    pub comparison: Vec<(&'a str, &'a SuiteReport)>,
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A Markdown table as an HTML table.
fn md_to_html_table(md: &str) -> String {
    let mut out = String::from("<table>");
    for (i, line) in md.lines().filter(|l| l.starts_with('|')).enumerate() {
        if i == 1 {
            continue;
        }
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        let tag = if i == 0 { "th" } else { "td" };
        out.push_str("<tr>");
        for c in cells {
            out.push_str(&format!("<{tag}>{}</{tag}>", html_escape(c)));
        }
        out.push_str("</tr>");
    }
    out.push_str("</table>");
    out
}

impl Report<'_> {
    /// Writes `dir/report.md`, `dir/report.html` and `dir/img/*.png`, each atomically.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let img_dir = dir.join("img");
        std::fs::create_dir_all(&img_dir).map_err(|e| crate::error::Error::BadFile {
            path: img_dir.display().to_string(),
            message: format!("cannot create: {e}"),
        })?;
        let mut md = format!("# {}\n\n", self.title);
        let mut html = format!(
            "<!doctype html><html><head><meta charset=\"utf-8\"><title>{t}</title><style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}table{{border-collapse:collapse;font-size:13px}}td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}}img{{max-width:100%}}</style></head><body><h1>{t}</h1><table>",
            t = html_escape(&self.title)
        );
        for (k, v) in &self.summary {
            md.push_str(&format!("- **{k}**: {v}\n"));
            html.push_str(&format!(
                "<tr><th>{}</th><td style=\"text-align:left\">{}</td></tr>",
                html_escape(k),
                html_escape(v)
            ));
        }
        html.push_str("</table>");
        md.push_str("\n## Samples\n\n");
        html.push_str("<h2>Samples</h2>");
        for (i, g) in self.grids.iter().enumerate() {
            let name = format!("sample_{i}.png");
            save_image(
                &img_dir.join(&name),
                &image::DynamicImage::ImageRgb8(mosaic(&g.rows)),
            )?;
            let captions: Vec<&str> = g.rows.iter().map(|r| r.0.as_str()).collect();
            md.push_str(&format!("### {}\n\nRows: {}. Columns: the six cameras in ring order.\n\n![{}](img/{name})\n\n", g.title, captions.join("; "), g.title));
            html.push_str(&format!("<h3>{}</h3><p>Rows: {}. Columns: the six cameras in ring order.</p><img src=\"img/{name}\">", html_escape(&g.title), html_escape(&captions.join("; "))));
        }
        save_image(
            &img_dir.join("loss.png"),
            &image::DynamicImage::ImageRgb8(loss_png(self.losses)),
        )?;
        md.push_str("## Training loss\n\n![loss](img/loss.png)\n\n");
        html.push_str(&format!("<h2>Training loss</h2>{}", loss_svg(self.losses)));
        md.push_str("## Robustness (paper Table 2 layout)\n\n");
        html.push_str("<h2>Robustness (paper Table 2 layout)</h2>");
        for (heading, rep) in &self.tables {
            let t = markdown_table(&rep.rows);
            let extra = format!(
                "{}{}Ground truth: {}.",
                rep.mrr
                    .map_or(String::new(), |m| format!("mRR {:.2}%. ", 100.0 * m)),
                rep.mce
                    .map_or(String::new(), |m| format!("mCE {:.2}%. ", 100.0 * m)),
                rep.resolution_note
            );
            md.push_str(&format!("### {heading}\n\n{t}\n{extra}\n\n"));
            html.push_str(&format!(
                "<h3>{}</h3>{}<p>{}</p>",
                html_escape(heading),
                md_to_html_table(&t),
                html_escape(&extra)
            ));
        }
        let cmp = comparison_table(&self.comparison);
        md.push_str(&format!("## Untrained beside trained\n\n{cmp}\n"));
        html.push_str(&format!(
            "<h2>Untrained beside trained</h2>{}</body></html>\n",
            md_to_html_table(&cmp)
        ));
        write_atomic(&dir.join("report.md"), md.as_bytes())?;
        write_atomic(&dir.join("report.html"), html.as_bytes())
    }
}
