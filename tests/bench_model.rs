//! `dino-sd bench model` end to end on the tiny preset: one JSON line whose timing, memory and FLOP
//! fields are present and positive (no timing thresholds: the machine is shared), and bad input
//! rejected before any model is built.

mod common;
use common::{dev, dino_sd_output};

fn bench(args: &[&str]) -> std::process::Output {
    dino_sd_output(&[&["bench", "model"][..], args].concat())
}

fn positive(v: &serde_json::Value, k: &str) -> f64 {
    let x = v
        .get(k)
        .and_then(|x| x.as_f64())
        .unwrap_or_else(|| panic!("field {k} missing or not a number in {v}"));
    assert!(x > 0.0 && x.is_finite(), "{k} = {x} in {v}");
    x
}

#[test]
fn tiny_model_prints_one_json_line_with_positive_fields() {
    if dev().is_none() {
        return;
    }
    let out = bench(&[
        "--preset", "tiny", "--size", "28x42", "--iters", "1", "--warmup", "0", "--json",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "bench model failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "expected one JSON line: {stdout}");
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(v["engine"], "dino-sd");
    assert_eq!(v["preset"], "tiny");
    assert_eq!(v["size"], "28x42");
    assert_eq!(v["views"], 6);
    assert_eq!(v["mode"], "model");
    assert!(v["adapter"].as_str().is_some_and(|a| !a.is_empty()), "{v}");
    for k in [
        "infer_ms",
        "peak_bytes",
        "param_bytes",
        "gflop",
        "infer_gflops",
    ] {
        positive(&v, k);
    }
    // The pool's peak covers at least the parameters; infer_gpu_ms is null where there are no timestamps.
    assert!(v["peak_bytes"].as_f64() >= v["param_bytes"].as_f64(), "{v}");
    assert!(
        v["infer_gpu_ms"].is_null() || v["infer_gpu_ms"].as_f64().is_some_and(|g| g > 0.0),
        "{v}"
    );
    assert!(
        v["train_step_ms"].is_null(),
        "no --train, no training figure: {v}"
    );
}

#[test]
fn bad_size_and_view_count_are_rejected_with_a_hint() {
    if dev().is_none() {
        return;
    }
    let out = bench(&[
        "--preset", "tiny", "--size", "30x42", "--iters", "1", "--warmup", "0",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("28") && err.contains("42"),
        "should name the nearest valid sizes: {err}"
    );
    let out = bench(&[
        "--preset", "tiny", "--size", "28x42", "--views", "4", "--iters", "1", "--warmup", "0",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--encoder-only"));
}
