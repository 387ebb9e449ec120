//! The 18 RoboDepth corruptions against their peers (fixtures from tools/gen_corrupt_golden.py:
//! imagecorruptions 1.1.2, Pillow, OpenCV, scikit-image, NumPy; see golden.json "versions").
//!
//! * deterministic kinds at every severity: PSNR against the peer (40 dB; jpeg 30 dB against
//!   Pillow's libjpeg; color_quant bit-exact against Pillow's posterize);
//! * seeded kinds: with NumPy's stream reproduced, PSNR against the peer at the same seed;
//! * every random kind: noise statistics of (corrupted - clean) against the peer's, per seed;
//! * determinism, every kind x severity changes the image, refusals, the CLI end to end.

use dino_sd::data::corrupt::{corrupt, Kind};
use image::RgbImage;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/corrupt")
}

fn golden() -> Value {
    let text = std::fs::read_to_string(fixtures().join("golden.json"))
        .expect("golden.json; run tools/gen_corrupt_golden.py");
    serde_json::from_str(&text).expect("golden.json parses")
}

fn load(name: &str) -> RgbImage {
    dino_sd::data::io::read_rgb(&fixtures().join(name)).unwrap()
}

fn clean() -> RgbImage {
    load("clean.png")
}

fn psnr(a: &RgbImage, b: &RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let mse = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.as_raw().len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// Mean and standard deviation of (out - clean), and per-channel means, in 0..255 units.
fn diff_stats(out: &RgbImage, clean: &RgbImage) -> (f64, f64, [f64; 3]) {
    let d: Vec<f64> = out
        .as_raw()
        .iter()
        .zip(clean.as_raw())
        .map(|(&o, &c)| o as f64 - c as f64)
        .collect();
    let n = d.len() as f64;
    let mean = d.iter().sum::<f64>() / n;
    let std = (d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    let mut rgb = [0.0; 3];
    d.chunks_exact(3)
        .for_each(|p| (0..3).for_each(|c| rgb[c] += p[c] / (n / 3.0)));
    (mean, std, rgb)
}

fn entry_kind(e: &Value) -> (Kind, u8) {
    (
        Kind::from_name(e["kind"].as_str().unwrap()).unwrap(),
        e["severity"].as_u64().unwrap() as u8,
    )
}

#[test]
fn deterministic_kinds_match_the_peer() {
    let (g, x) = (golden(), clean());
    let mut failures = vec![];
    for e in g["deterministic"].as_array().unwrap() {
        let (kind, s) = entry_kind(e);
        let (ours, peer) = (
            corrupt(&x, kind, s, 0).unwrap(),
            load(e["file"].as_str().unwrap()),
        );
        let db = psnr(&ours, &peer);
        let need = match kind {
            Kind::ColorQuant => f64::INFINITY,
            Kind::JpegCompression => 30.0,
            _ => 40.0,
        };
        println!("{kind:>17} s{s}: {db:6.2} dB (need {need})");
        if db < need {
            failures.push(format!("{kind} s{s}: {db:.2} dB < {need}"));
        }
    }
    assert!(
        failures.is_empty(),
        "below the peer threshold: {failures:#?}"
    );
}

/// With NumPy's MT19937 stream reproduced, the random kinds follow the peer draw for draw.
#[test]
fn seeded_kinds_follow_the_numpy_stream() {
    let (g, x) = (golden(), clean());
    let mut failures = vec![];
    for e in g["seeded"].as_array().unwrap() {
        let (kind, s) = entry_kind(e);
        let seed = e["seed"].as_u64().unwrap();
        let db = psnr(
            &corrupt(&x, kind, s, seed).unwrap(),
            &load(e["file"].as_str().unwrap()),
        );
        println!("{kind:>17} s{s} seed {seed}: {db:6.2} dB");
        if db < 40.0 {
            failures.push(format!("{kind} s{s}: {db:.2} dB < 40"));
        }
    }
    assert!(
        failures.is_empty(),
        "seeded kinds off the peer: {failures:#?}"
    );
}

/// Tolerances on (out - clean) in 0..255 units: |mean| within 0.5 + 3 %, std within 0.5 + 5 %.
fn close(got: f64, want: f64, abs: f64, rel: f64) -> bool {
    (got - want).abs() <= abs + rel * want.abs()
}

#[test]
fn random_kinds_match_the_peer_noise_statistics() {
    let (g, x) = (golden(), clean());
    let mut failures = vec![];
    for e in g["stats"].as_array().unwrap() {
        let (kind, s) = entry_kind(e);
        let mut frost = vec![];
        for p in e["per_seed"].as_array().unwrap() {
            let seed = p["seed"].as_u64().unwrap();
            let out = corrupt(&x, kind, s, seed).unwrap();
            let (mean, std, rgb) = diff_stats(&out, &x);
            let (pm, ps) = (p["mean"].as_f64().unwrap(), p["std"].as_f64().unwrap());
            println!("{kind:>17} s{s} seed {seed}: mean {mean:8.3} (peer {pm:8.3})  std {std:7.3} (peer {ps:7.3})");
            let ok = match kind {
                Kind::Frost => {
                    frost.push((rgb, std, p));
                    true
                }
                Kind::ImpulseNoise => {
                    ["frac_changed", "frac_salt", "frac_pepper"]
                        .iter()
                        .all(|k| {
                            let mine = impulse_fraction(&out, &x, k);
                            println!(
                                "{:>17}    {k}: {mine:.4} (peer {:.4})",
                                "",
                                p[k].as_f64().unwrap()
                            );
                            close(mine, p[k].as_f64().unwrap(), 0.01, 0.0)
                        })
                        && close(mean, pm, 2.0, 0.0)
                        && close(std, ps, 1.0, 0.05)
                }
                _ => close(mean, pm, 0.5, 0.03) && close(std, ps, 0.5, 0.05),
            };
            if !ok {
                failures.push(format!("{kind} s{s} seed {seed}: mean {mean:.3}/{pm:.3} std {std:.3}/{ps:.3} rgb {rgb:?}"));
            }
        }
        if !frost.is_empty() && !frost_close(&frost) {
            failures.push(format!(
                "frost s{s}: seed-averaged channel change or spread off the peer"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "statistics off the peer: {failures:#?}"
    );
}

/// Procedural frost against photographs (same look per seed, other texture): the per-channel
/// mean change averaged over the seeds within 6 levels, the spread within 20 %.
fn frost_close(per_seed: &[([f64; 3], f64, &Value)]) -> bool {
    let n = per_seed.len() as f64;
    let avg = |f: &dyn Fn(&([f64; 3], f64, &Value)) -> f64| per_seed.iter().map(f).sum::<f64>() / n;
    let rgb_ok = (0..3).all(|c| {
        let (mine, peer) = (
            avg(&|e| e.0[c]),
            avg(&|e| e.2["mean_rgb"][c].as_f64().unwrap()),
        );
        println!(
            "{:>17}    channel {c} mean change {mine:7.3} (peer {peer:7.3})",
            "frost"
        );
        close(mine, peer, 6.0, 0.0)
    });
    let (mine, peer) = (avg(&|e| e.1), avg(&|e| e.2["std"].as_f64().unwrap()));
    println!("{:>17}    spread {mine:7.3} (peer {peer:7.3})", "frost");
    rgb_ok && close(mine, peer, 0.0, 0.2)
}

fn impulse_fraction(out: &RgbImage, clean: &RgbImage, which: &str) -> f64 {
    let n = out.as_raw().len() as f64;
    let count = |f: &dyn Fn(u8, u8) -> bool| {
        out.as_raw()
            .iter()
            .zip(clean.as_raw())
            .filter(|(&o, &c)| f(o, c))
            .count() as f64
            / n
    };
    match which {
        "frac_changed" => count(&|o, c| o != c),
        "frac_salt" => count(&|o, _| o == 255),
        _ => count(&|o, _| o == 0),
    }
}

#[test]
fn same_seed_same_image_and_seeds_differ() {
    let x = clean();
    for kind in Kind::ALL {
        let a = corrupt(&x, kind, 3, 7).unwrap();
        assert_eq!(
            a,
            corrupt(&x, kind, 3, 7).unwrap(),
            "{kind} is not deterministic per seed"
        );
        if kind.is_random() {
            assert_ne!(
                a,
                corrupt(&x, kind, 3, 8).unwrap(),
                "{kind}: seeds 7 and 8 give the same image"
            );
        }
    }
}

#[test]
fn every_kind_and_severity_changes_the_image() {
    let x = clean();
    for kind in Kind::ALL {
        for s in 1..=5 {
            let out = corrupt(&x, kind, s, 42).unwrap();
            assert_eq!(
                out.dimensions(),
                x.dimensions(),
                "{kind} s{s} changed the size"
            );
            assert_ne!(out, x, "{kind} s{s} left the image unchanged");
        }
    }
}

#[test]
fn bad_severities_names_and_sizes_are_refused() {
    let x = clean();
    for s in [0u8, 6] {
        let msg = corrupt(&x, Kind::Fog, s, 0).unwrap_err().to_string();
        assert!(
            msg.contains(&s.to_string()) && msg.contains("1 (mildest) to 5"),
            "{msg}"
        );
    }
    let msg = Kind::from_name("fogg").unwrap_err().to_string();
    assert!(msg.contains("\"fogg\""), "{msg}");
    for k in Kind::ALL {
        assert!(msg.contains(k.name()), "{msg} lacks {k}");
        assert_eq!(Kind::from_name(k.name()).unwrap(), k);
    }
    let tiny = RgbImage::new(31, 40);
    let msg = corrupt(&tiny, Kind::Brightness, 1, 0)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("31x40") && msg.contains("at least 32"),
        "{msg}"
    );
}

fn cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args(args)
        .output()
        .expect("run dino-sd")
}

#[test]
fn cli_corrupts_a_file_end_to_end() {
    let dir = std::env::temp_dir().join(format!("dino-sd-corrupt-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = fixtures().join("clean.png");
    let out = dir.join("fog.png");
    let o = cli(&[
        "corrupt",
        "--kind",
        "fog",
        "--severity",
        "3",
        "--seed",
        "42",
        input.to_str().unwrap(),
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = dino_sd::data::io::read_rgb(&out).unwrap();
    assert_eq!(got, corrupt(&clean(), Kind::Fog, 3, 42).unwrap());

    let bad = |args: &[&str], needle: &str| {
        let o = cli(args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(
            !o.status.success() && err.contains(needle),
            "{args:?}: {err}"
        );
    };
    let inp = input.to_str().unwrap();
    let o2 = dir.join("x.png");
    let o2 = o2.to_str().unwrap();
    bad(
        &["corrupt", "--kind", "haze", "--severity", "1", inp, o2],
        "zoom_blur",
    );
    bad(
        &["corrupt", "--kind", "fog", "--severity", "6", inp, o2],
        "1 (mildest) to 5",
    );
    bad(
        &[
            "corrupt",
            "--kind",
            "fog",
            "--severity",
            "1",
            "/nonexistent/in.png",
            o2,
        ],
        "/nonexistent/in.png",
    );
    bad(
        &[
            "corrupt",
            "--kind",
            "fog",
            "--severity",
            "1",
            inp,
            "/nonexistent/dir/out.png",
        ],
        "/nonexistent/dir",
    );
    assert!(!Path::new(o2).exists(), "a refused run wrote its output");
    std::fs::remove_dir_all(&dir).unwrap();
}
