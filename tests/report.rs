//! The report's charts (viz::chart, plotters SVG): axes named, a legend entry per series shown, a
//! bar per value, switched-off terms left out, and mismatched input refused with a message. No GPU.
//! tools/report-check.sh opens a whole report in headless Chromium (run by .ci/run).

use dino_sd::viz::chart::{grouped_bars, loss_chart, Series};

fn series(name: &str, points: Vec<(f64, f64)>, dashed: bool) -> Series {
    Series {
        name: name.into(),
        points,
        dashed,
    }
}

/// Filled rectangles of one colour (`fill="#RRGGBB"`) in an SVG.
fn rects_of(svg: &str, rgb: (u8, u8, u8)) -> usize {
    let fill = format!("fill=\"#{:02X}{:02X}{:02X}\"", rgb.0, rgb.1, rgb.2);
    svg.match_indices("<rect")
        .filter(|(i, _)| svg[*i..].split('>').next().unwrap().contains(&fill))
        .count()
}

#[test]
fn loss_chart_names_its_axes_and_every_term_it_draws() {
    let steps = |f: fn(f64) -> f64| (0..50).map(|s| (s as f64, f(s as f64))).collect();
    let svg = loss_chart(
        "Training loss terms",
        &[
            series("SILog", steps(|s| 2.0 / (1.0 + s)), false),
            series("edge-aware smoothness", steps(|s| 1e-3 * (1.0 + s)), false),
            series("AugMix consistency (JSD)", steps(|_| 0.0), false),
            series("total (weighted sum)", steps(|s| 2.1 / (1.0 + s)), true),
        ],
    )
    .unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..60.min(svg.len())]);
    for part in [
        "Training loss terms",
        "optimizer step",
        "loss (log scale)",
        "SILog",
        "edge-aware smoothness",
        "total (weighted sum)",
    ] {
        assert!(svg.contains(part), "the chart lacks {part:?}");
    }
    // An all-zero term cannot be drawn on a log axis: it is left out, legend included.
    assert!(!svg.contains("AugMix"), "a zero term was drawn");
    // Decade ticks of the log axis read as numbers, not as 0.000.
    let ticks: Vec<&str> = svg
        .split("</text>")
        .filter_map(|t| t.rsplit('>').next().map(str::trim))
        .collect();
    assert!(
        ticks.contains(&"1e-3") || ticks.contains(&"0.01"),
        "no decade tick labels: {ticks:?}"
    );
    assert!(!ticks.contains(&"0.000"));
    // Two solid lines and the dashed total (drawn as short segments).
    assert!(svg.matches("<polyline").count() >= 3);
}

#[test]
fn grouped_bars_draw_one_bar_per_value_and_label_every_category() {
    let cats: Vec<String> = ["clean", "fog (s3)", "jpeg_compression (s3)"]
        .map(String::from)
        .to_vec();
    let vals = |v: [f64; 3]| v.iter().enumerate().map(|(i, &x)| (i as f64, x)).collect();
    let svg = grouped_bars(
        "AbsRel per condition (lower is better)",
        "AbsRel",
        &cats,
        &[
            series("untrained", vals([0.9, 0.95, 0.92]), false),
            series("trained", vals([0.3, 0.4, 0.35]), false),
        ],
    )
    .unwrap();
    for part in cats
        .iter()
        .map(String::as_str)
        .chain(["AbsRel", "untrained", "trained"])
    {
        assert!(svg.contains(part), "the chart lacks {part:?}");
    }
    // Three bars and one legend swatch per series, in the series' colours.
    assert_eq!(rects_of(&svg, (0, 114, 178)), 4);
    assert_eq!(rects_of(&svg, (213, 94, 0)), 4);

    let e = grouped_bars(
        "t",
        "AbsRel",
        &cats,
        &[series("short", vals([0.1, 0.2, 0.3])[..2].to_vec(), false)],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("\"short\" has 2 values for 3 categories"), "{e}");
}
