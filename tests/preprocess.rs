//! Golden tests of test-time preprocessing and depth metrics against their peers, from
//! tools/gen_preprocess_golden.py (scikit-image 0.26, PyWavelets 1.8, OpenCV 5.1, Pillow 13, NumPy):
//! sigma to 1e-3 relative; wavelet and NL-means at >= 40 dB PSNR on the float output
//! (PSNR = 10 log10(1 / MSE), peak 1.0, MSE over every pixel and channel); both equalisers and the
//! cv2 resize exact or to float32 rounding; the SurroundDepth metrics to 1e-5; and the three
//! commands end to end.

use dino_sd::data::io::{read_npy, read_rgb};
use dino_sd::data::preprocess::nlm::{denoise_nl_means, NlmParams};
use dino_sd::data::preprocess::sigma::estimate_sigma_rgb;
use dino_sd::data::preprocess::wavelet::{denoise_wavelet, Shrink};
use dino_sd::data::preprocess::{equalize, to_float, Denoise, Equalize, Pipeline, Plane};
use dino_sd::data::sample::DepthMap;
use dino_sd::eval::metrics::{evaluate, resize_bilinear, EvalOptions};
use image::RgbImage;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const STEMS: [&str; 5] = [
    "clean_48x64",
    "noisy_48x64",
    "noisy_33x47",
    "lowcontrast_33x47",
    "flatred_16x16",
];
const MIN_PSNR_DB: f64 = 40.0;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/preprocess")
        .join(name)
}

fn golden() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("golden.json")).unwrap()).unwrap()
}

fn image(stem: &str) -> RgbImage {
    read_rgb(&fixture(&format!("{stem}.png"))).unwrap()
}

/// An (H, W, 3) float32 .npy as three planes.
fn read_planes(name: &str) -> Vec<Plane> {
    let (v, shape) = read_npy(&fixture(name)).unwrap();
    assert_eq!((shape.len(), shape[2]), (3, 3), "{name}: shape {shape:?}");
    let (h, w) = (shape[0], shape[1]);
    (0..3)
        .map(|c| Plane::new(h, w, (0..h * w).map(|i| v[i * 3 + c] as f64).collect()))
        .collect()
}

/// PSNR in dB with peak 1 over all channels, skipping channels whose reference is NaN (skimage's
/// result for a flat channel, see wavelet.rs); those must come back unchanged from `input`.
fn psnr(got: &[Plane], want: &[Plane], input: &[Plane], what: &str) -> f64 {
    let (mut se, mut n) = (0.0, 0usize);
    for c in 0..3 {
        if want[c].data.iter().any(|v| v.is_nan()) {
            assert_eq!(
                got[c], input[c],
                "{what}: channel {c} (NaN in the reference) should pass through"
            );
            continue;
        }
        se += got[c]
            .data
            .iter()
            .zip(&want[c].data)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>();
        n += got[c].data.len();
    }
    10.0 * (n as f64 / se.max(1e-300)).log10()
}

#[test]
fn sigma_matches_skimage_to_1e_3_relative() {
    let g = golden();
    for stem in STEMS {
        let got = estimate_sigma_rgb(&image(stem));
        let want: Vec<f64> = g["sigma"][stem]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for c in 0..3 {
            let err = (got[c] - want[c]).abs();
            // Sigmas of ~1e-17 (a clean, linear channel) are rounding noise on both sides.
            assert!(
                err <= 1e-3 * want[c].abs() + 1e-12,
                "{stem} channel {c}: got {} want {} (rel {:e})",
                got[c],
                want[c],
                err / want[c]
            );
            println!(
                "sigma {stem} c{c}: {:.9} vs {:.9} rel {:.2e}",
                got[c],
                want[c],
                err / want[c].abs().max(1e-300)
            );
        }
    }
}

#[test]
fn wavelet_matches_skimage_at_40_db() {
    for stem in STEMS {
        let input = to_float(&image(stem));
        for (shrink, tag) in [(Shrink::Bayes, "bayes"), (Shrink::Visu, "visu")] {
            let want = read_planes(&format!("wavelet_{tag}_{stem}.npy"));
            let got = denoise_wavelet(&input, shrink);
            let db = psnr(&got, &want, &input, &format!("wavelet {tag} {stem}"));
            println!("wavelet {tag} {stem}: {db:.1} dB");
            assert!(db >= MIN_PSNR_DB, "wavelet {tag} {stem}: {db:.1} dB");
        }
    }
}

#[test]
fn nlm_matches_skimage_at_40_db() {
    let g = golden();
    for stem in ["noisy_48x64", "noisy_33x47", "lowcontrast_33x47"] {
        let input = to_float(&image(stem));
        let sigma: f64 = g["sigma"][stem]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .sum::<f64>()
            / 3.0;
        let got = denoise_nl_means(
            &input,
            &NlmParams {
                patch_size: 5,
                patch_distance: 6,
                h: 1.1 * sigma,
                sigma: 0.0,
            },
        );
        let db = psnr(&got, &read_planes(&format!("nlm_{stem}.npy")), &input, stem);
        println!("nlm {stem}: {db:.1} dB");
        assert!(db >= MIN_PSNR_DB, "nlm {stem}: {db:.1} dB");
    }
    let case = &g["nlm_sigma_noisy_33x47"];
    let params = NlmParams {
        patch_size: 5,
        patch_distance: 6,
        h: case["h"].as_f64().unwrap(),
        sigma: case["sigma"].as_f64().unwrap(),
    };
    let input = to_float(&image("noisy_33x47"));
    let db = psnr(
        &denoise_nl_means(&input, &params),
        &read_planes("nlm_sigma_noisy_33x47.npy"),
        &input,
        "nlm sigma",
    );
    println!("nlm with sigma noisy_33x47: {db:.1} dB");
    assert!(db >= MIN_PSNR_DB, "nlm with sigma: {db:.1} dB");
}

#[test]
fn dino_sd_pipeline_matches_denoise_py() {
    for stem in STEMS {
        let got = Pipeline::dino_sd().apply(&image(stem));
        let want = image(&format!("dinosd_{stem}"));
        let diff: Vec<i32> = got
            .as_raw()
            .iter()
            .zip(want.as_raw())
            .map(|(&a, &b)| a as i32 - b as i32)
            .collect();
        let off = diff.iter().filter(|&&d| d != 0).count();
        println!(
            "dino-sd pipeline {stem}: {off} of {} values differ",
            diff.len()
        );
        assert_eq!(
            off,
            0,
            "{stem}: {off} values differ, max {}",
            diff.iter().map(|d| d.abs()).max().unwrap()
        );
    }
}

#[test]
fn equalizers_are_exact() {
    for stem in STEMS {
        let img = image(stem);
        assert_eq!(
            equalize::cv2_equalize_rgb(&img),
            image(&format!("cv2eq_{stem}")),
            "cv2 {stem}"
        );
        assert_eq!(
            equalize::pil_equalize(&img),
            image(&format!("pileq_{stem}")),
            "pil {stem}"
        );
        assert_eq!(Equalize::Cv2.apply(&img), image(&format!("cv2eq_{stem}")));
    }
}

#[test]
fn resize_matches_cv2_inter_linear() {
    let (src, s) = read_npy(&fixture("resize_src_7x11.npy")).unwrap();
    for (dh, dw) in [(24, 40), (5, 4), (7, 11), (13, 6)] {
        let (want, _) = read_npy(&fixture(&format!("resize_7x11_to_{dh}x{dw}.npy"))).unwrap();
        let got = resize_bilinear(&src, (s[0], s[1]), (dh, dw));
        let err = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(err <= 1e-5, "resize to {dh}x{dw}: max error {err}");
    }
}

fn close(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 1e-5 * want.abs().max(1.0),
        "{what}: got {got}, want {want}"
    );
}

#[test]
fn metrics_match_surround_depth() {
    let (gt, gs) = read_npy(&fixture("depth_gt.npy")).unwrap();
    for case in golden()["metrics"].as_array().unwrap() {
        let (pred, ps) = read_npy(&fixture(case["pred"].as_str().unwrap())).unwrap();
        let opts = EvalOptions {
            min_depth: case["min"].as_f64().unwrap() as f32,
            max_depth: case["max"].as_f64().unwrap() as f32,
            median_scaling: case["median"].as_bool().unwrap(),
            pred_scale: 1.0,
        };
        let e = evaluate(
            &DepthMap {
                width: ps[1],
                height: ps[0],
                data: pred.to_vec(),
            },
            &DepthMap {
                width: gs[1],
                height: gs[0],
                data: gt.to_vec(),
            },
            &opts,
        )
        .unwrap();
        let want = &case["metrics"];
        let m = serde_json::to_value(e.metrics).unwrap();
        for k in ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"] {
            close(
                m[k].as_f64().unwrap(),
                want[k].as_f64().unwrap(),
                &format!("{case}: {k}"),
            );
        }
        assert_eq!(e.valid as u64, want["valid"].as_u64().unwrap());
        match (e.ratio, want["ratio"].as_f64()) {
            (Some(r), Some(w)) => close(r, w, "ratio"),
            (None, None) => {}
            other => panic!("ratio mismatch {other:?}"),
        }
    }
}

#[test]
fn nlm_and_wavelet_speed_at_dino_sd_resolution() {
    // 294 x 532 (DINO-SD's network input), a noisy tiling of a fixture.
    let src = image("noisy_48x64");
    let img = RgbImage::from_fn(532, 294, |x, y| *src.get_pixel(x % 64, y % 48));
    for d in [Denoise::Nlm, Denoise::WaveletBayes] {
        let t0 = std::time::Instant::now();
        let out = d.apply(&img);
        let s = t0.elapsed().as_secs_f64();
        println!("{} on 294x532: {s:.3} s", d.name());
        assert_ne!(out, img);
        assert!(s < 30.0, "{} took {s:.1} s", d.name());
    }
}

/// The gated wavelet denoiser (the paper's denoiser behind the authors' gate): a clean image comes
/// back byte-identical, a noisy one is what the ungated VisuShrink makes of it; the gate is the
/// authors' (mean skimage sigma > 0.01), checked on both fixtures' measured sigma.
#[test]
fn gated_wavelet_leaves_clean_images_untouched() {
    use dino_sd::data::preprocess::{sigma::mean_sigma_rgb, NOISE_GATE};
    let clean = image("clean_48x64");
    let noisy = image("noisy_48x64");
    assert!(
        mean_sigma_rgb(&clean) <= NOISE_GATE,
        "the clean fixture reads as noisy"
    );
    assert!(
        mean_sigma_rgb(&noisy) > NOISE_GATE,
        "the noisy fixture reads as clean"
    );
    assert_eq!(Denoise::WaveletVisuGated.apply(&clean), clean);
    assert_ne!(
        Denoise::WaveletVisu.apply(&clean),
        clean,
        "VisuShrink alone changes it"
    );
    let out = Denoise::WaveletVisuGated.apply(&noisy);
    assert_ne!(out, noisy);
    assert_eq!(out, Denoise::WaveletVisu.apply(&noisy));
    assert_eq!(
        Denoise::from_name("wavelet-visu-gated").unwrap(),
        Denoise::WaveletVisuGated
    );
}

// ---- the commands ----

fn cli(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dino-sd-pre-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn cli_preprocess_writes_the_pipeline_output() {
    let dir = tmp_dir("pp");
    let input = fixture("noisy_33x47.png");
    for (d, e) in [
        ("nlm", "cv2"),
        ("wavelet-bayes", "pil"),
        ("wavelet-visu", "none"),
        ("none", "cv2"),
    ] {
        let out = dir.join(format!("{d}-{e}.png"));
        let (ok, stdout, stderr) = cli(&[
            "preprocess",
            "--denoise",
            d,
            "--equalize",
            e,
            input.to_str().unwrap(),
            out.to_str().unwrap(),
        ]);
        assert!(ok, "{d}/{e}: {stderr}");
        let line: Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!(line["denoise"], d);
        let pipeline = Pipeline {
            denoise: Denoise::from_name(d).unwrap(),
            equalize: Equalize::from_name(e).unwrap(),
        };
        assert_eq!(
            read_rgb(&out).unwrap(),
            pipeline.apply(&read_rgb(&input).unwrap()),
            "{d}/{e}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn cli_estimate_sigma_prints_one_json_line() {
    let (ok, stdout, stderr) = cli(&[
        "estimate-sigma",
        fixture("noisy_48x64.png").to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert_eq!(stdout.lines().count(), 1);
    let v: Value = serde_json::from_str(stdout.trim()).unwrap();
    let want = &golden()["sigma"]["noisy_48x64"];
    let sig: Vec<f64> = v["sigma"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for c in 0..3 {
        assert!((sig[c] - want[c].as_f64().unwrap()).abs() < 1e-9);
    }
    assert!((v["mean"].as_f64().unwrap() - sig.iter().sum::<f64>() / 3.0).abs() < 1e-12);
}

#[test]
fn cli_metrics_prints_the_seven_metrics() {
    let g = golden();
    let case = g["metrics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["pred"] == "depth_pred_small.npy" && c["median"] == true && c["max"] == 80.0)
        .unwrap();
    let (pred, gt) = (fixture("depth_pred_small.npy"), fixture("depth_gt.npy"));
    let (ok, stdout, stderr) = cli(&[
        "metrics",
        "--pred",
        pred.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
        "--median-scaling",
    ]);
    assert!(ok, "{stderr}");
    let v: Value = serde_json::from_str(stdout.trim()).unwrap();
    for k in [
        "abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "ratio",
    ] {
        close(
            v[k].as_f64().unwrap(),
            case["metrics"][k].as_f64().unwrap(),
            k,
        );
    }
    let dee = (v["abs_rel"].as_f64().unwrap() - v["a1"].as_f64().unwrap() + 1.0) / 2.0;
    close(v["dee"].as_f64().unwrap(), dee, "dee");
}

#[test]
fn cli_errors_are_clear() {
    let dir = tmp_dir("err");
    let input = fixture("noisy_33x47.png");
    let (inp, out) = (input.to_str().unwrap(), dir.join("o.png"));
    let out = out.to_str().unwrap();
    let (ok, _, err) = cli(&["preprocess", "--denoise", "bilateral", inp, out]);
    assert!(
        !ok && err.contains("bilateral")
            && err.contains("none, wavelet-bayes, wavelet-visu, wavelet-visu-gated, nlm"),
        "{err}"
    );
    let (ok, _, err) = cli(&["preprocess", "--equalize", "clahe", inp, out]);
    assert!(!ok && err.contains("none, cv2, pil"), "{err}");
    let (ok, _, err) = cli(&["preprocess", "--denoise", "nlm", "/nonexistent/x.png", out]);
    assert!(!ok && err.contains("/nonexistent/x.png"), "{err}");
    let truncated = dir.join("trunc.png");
    std::fs::write(&truncated, &std::fs::read(&input).unwrap()[..200]).unwrap();
    let (ok, _, err) = cli(&["estimate-sigma", truncated.to_str().unwrap()]);
    assert!(!ok && err.contains("trunc.png"), "{err}");
    let (ok, _, err) = cli(&["preprocess", inp, dir.join("o.tiff").to_str().unwrap()]);
    assert!(!ok && err.contains(".png"), "{err}");
    let (ok, _, err) = cli(&[
        "metrics",
        "--pred",
        inp,
        "--gt",
        fixture("depth_gt.npy").to_str().unwrap(),
    ]);
    assert!(
        !ok && err.contains("noisy_33x47.png") && err.contains(".npy"),
        "{err}"
    );
    let (ok, _, err) = cli(&[
        "metrics",
        "--pred",
        fixture("depth_pred.npy").to_str().unwrap(),
        "--gt",
        fixture("depth_gt.npy").to_str().unwrap(),
        "--min",
        "100",
        "--max",
        "200",
    ]);
    assert!(!ok && err.contains("no ground-truth pixel"), "{err}");
    assert!(!dir.join("o.png").exists(), "a failed run left an output");
    std::fs::remove_dir_all(&dir).unwrap();
}
