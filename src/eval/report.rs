//! The demo's report: `report.md` and a self-contained `report.html` (images beside it under
//! `img/`) with, per shown sample, the six input views, the predicted depth (turbo) and the error
//! maps; the training loss terms over the steps and AbsRel per condition as charts (SVG, drawn by
//! `viz::chart`); and the robustness tables in the layout of the paper's Table 2, the untrained
//! model beside the trained one.

use super::protocol::{markdown_table, SuiteReport, SuiteRow};
use crate::data::io::{save_image, write_atomic};
use crate::error::Result;
use crate::viz::chart::{grouped_bars, loss_chart, Series};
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

/// AbsRel per condition of each column (a model or setting), as grouped bars.
pub fn abs_rel_chart(columns: &[(&str, &SuiteReport)]) -> Result<String> {
    let first = &columns
        .first()
        .ok_or_else(|| crate::error::Error::Eval("no evaluation to chart".into()))?
        .1
        .rows;
    let categories: Vec<String> = first.iter().map(label).collect();
    let series: Vec<Series> = columns
        .iter()
        .map(|(name, rep)| Series {
            name: name.to_string(),
            points: (0..first.len())
                .map(|i| {
                    let v = rep.rows.get(i).map_or(f64::NAN, |r| r.metrics.abs_rel);
                    (i as f64, v)
                })
                .collect(),
            dashed: false,
        })
        .collect();
    grouped_bars(
        "AbsRel per condition (lower is better)",
        "AbsRel",
        &categories,
        &series,
    )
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
    /// The training loss terms over the optimizer steps.
    pub loss_terms: &'a [Series],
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
        let loss = loss_chart("Training loss terms", self.loss_terms)?;
        write_atomic(&img_dir.join("loss.svg"), loss.as_bytes())?;
        md.push_str("## Training loss\n\n![training loss terms](img/loss.svg)\n\n");
        html.push_str(
            "<h2>Training loss</h2><img src=\"img/loss.svg\" alt=\"training loss terms\">",
        );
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
        let bars = abs_rel_chart(&self.comparison)?;
        write_atomic(&img_dir.join("abs_rel.svg"), bars.as_bytes())?;
        md.push_str(&format!(
            "## Untrained beside trained\n\n![AbsRel per condition](img/abs_rel.svg)\n\n{cmp}\n"
        ));
        html.push_str(&format!(
            "<h2>Untrained beside trained</h2><img src=\"img/abs_rel.svg\" alt=\"AbsRel per condition\">{}</body></html>\n",
            md_to_html_table(&cmp)
        ));
        write_atomic(&dir.join("report.md"), md.as_bytes())?;
        write_atomic(&dir.join("report.html"), html.as_bytes())
    }
}
