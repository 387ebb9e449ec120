//! AugMix: the Pillow ops against Pillow's own output (tests/fixtures/augmix, from tools/gen_augmix_golden.py),
//! augmix.py's mixing arithmetic, the sampling distributions and the RoboDrive training rule. CPU only.
//!
//! Images: 56 wide x 40 high RGB (H x W x 3 u8).

use dino_sd::data::augmix::ops;
use dino_sd::data::augmix::rule::{rule_violations, Atomic, EVALUATION_CORRUPTIONS};
use dino_sd::data::augmix::{mix_reference, AugMix, Mixing, Op, DINO_SD_OPS};
use dino_sd::data::io::read_rgb;
use dino_sd::rng::Rng;
use image::RgbImage;
use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/augmix")
}

fn manifest() -> serde_json::Value {
    let text = std::fs::read_to_string(fixtures().join("manifest.json"))
        .expect("run tools/gen_augmix_golden.py");
    serde_json::from_str(&text).unwrap()
}

fn load(file: &str) -> RgbImage {
    read_rgb(&fixtures().join(file)).unwrap()
}

/// The op `name` at the already-sampled parameter `p` (a decimal string, as Python parsed it).
fn run_op(img: &RgbImage, name: &str, p: &str) -> RgbImage {
    let f: f64 = p.parse().unwrap();
    match name {
        "equalize" => ops::equalize(img),
        "autocontrast" => ops::autocontrast(img),
        "posterize" => ops::posterize(img, f as u32),
        "solarize" => ops::solarize(img, f as i32),
        "rotate" => ops::rotate(img, f),
        "shear_x" => ops::shear_x(img, f),
        "shear_y" => ops::shear_y(img, f),
        "translate_x" => ops::translate_x(img, f as i32),
        "translate_y" => ops::translate_y(img, f as i32),
        "sharpness" => ops::sharpness(img, f),
        other => panic!("unknown op {other} in the manifest"),
    }
}

/// Max |got - want| over all channel values and the fraction of values that differ at all.
fn compare(got: &RgbImage, want: &RgbImage) -> (u8, f64) {
    assert_eq!(got.dimensions(), want.dimensions());
    let diffs: Vec<u8> = got
        .iter()
        .zip(want.iter())
        .map(|(a, b)| a.abs_diff(*b))
        .collect();
    let max = diffs.iter().copied().max().unwrap_or(0);
    let differing = diffs.iter().filter(|&&d| d > 0).count() as f64 / diffs.len() as f64;
    (max, differing)
}

/// LUT ops must be exact; resampling ops within 1 on at least 99% of values (PIL rounding), and never more than
/// a few levels anywhere. Prints the measured figures per case.
#[test]
fn ops_match_pillow() {
    let man = manifest();
    let input = load(man["input"].as_str().unwrap());
    assert_eq!(input.dimensions(), (56, 40));
    let mut failures = Vec::new();
    for case in man["cases"].as_array().unwrap() {
        let (op, p) = (
            case["op"].as_str().unwrap(),
            case["param"].as_str().unwrap(),
        );
        let got = run_op(&input, op, p);
        let (max, differing) = compare(&got, &load(case["file"].as_str().unwrap()));
        println!(
            "{:<20} max |diff| {max}, differing values {:.3}%",
            case["name"].as_str().unwrap(),
            100.0 * differing
        );
        let exact = matches!(op, "equalize" | "solarize" | "posterize" | "autocontrast");
        let over_one = if max > 1 { differing } else { 0.0 };
        if (exact && max != 0) || (!exact && (over_one > 0.01 || max > 3)) {
            failures.push(format!(
                "{op}({p}): max {max}, {:.3}% differ",
                100.0 * differing
            ));
        }
    }
    assert!(failures.is_empty(), "Pillow mismatches: {failures:?}");
}

/// The resampling ops are in fact bit-exact: same double-precision expressions in the same order as Geometry.c,
/// Filter.c and Blend.c (x86-64, no FMA contraction on either side).
#[test]
fn resampling_ops_are_bit_exact() {
    let man = manifest();
    let input = load(man["input"].as_str().unwrap());
    for case in man["cases"].as_array().unwrap() {
        let (op, p) = (
            case["op"].as_str().unwrap(),
            case["param"].as_str().unwrap(),
        );
        let (max, _) = compare(
            &run_op(&input, op, p),
            &load(case["file"].as_str().unwrap()),
        );
        assert_eq!(max, 0, "{op}({p}) differs from Pillow by up to {max}");
    }
}

/// `ImageOps.equalize` can compute a LUT entry of 256 for the top bin; `Image.point` clamps it to 255
/// (Pillow 13 output for 511 zeros and one 255: unchanged).
#[test]
fn equalize_clamps_the_top_bin() {
    let mut img = RgbImage::new(512, 1);
    img.put_pixel(511, 0, image::Rgb([255, 255, 255]));
    assert_eq!(ops::equalize(&img), img);
}

#[test]
fn reference_mixing_matches_augmix_py() {
    let man = manifest();
    let input = load(man["input"].as_str().unwrap());
    let mix = &man["mix"];
    let chains: Vec<RgbImage> = mix["chains"]
        .as_array()
        .unwrap()
        .iter()
        .map(|chain| {
            chain
                .as_array()
                .unwrap()
                .iter()
                .fold(input.clone(), |img, step| {
                    run_op(
                        &img,
                        step["op"].as_str().unwrap(),
                        step["param"].as_str().unwrap(),
                    )
                })
        })
        .collect();
    let parse = |v: &serde_json::Value| v.as_str().unwrap().parse::<f64>().unwrap() as f32;
    let mixing = Mixing {
        weights: mix["ws"].as_array().unwrap().iter().map(parse).collect(),
        m: parse(&mix["m"]),
    };
    let want = load(mix["file"].as_str().unwrap());
    let got = mix_reference(&input, &chains, &mixing);
    let (max, differing) = compare(&got, &want);
    println!(
        "augmix.py mixing: max |diff| {max}, differing values {:.3}%",
        100.0 * differing
    );
    assert_eq!(max, 0);
    assert_eq!(AugMix::reference().mix(&input, &chains, &mixing), want);
}

#[test]
fn clean_mixing_is_a_convex_combination() {
    let input = load("input.png");
    let chains = vec![ops::equalize(&input), ops::rotate(&input, 5.0)];
    let same = Mixing {
        weights: vec![0.5, 0.5],
        m: 0.0,
    };
    assert_eq!(
        AugMix::paper().mix(&input, &chains, &same),
        input,
        "m = 0 returns the image"
    );
    let only_first = Mixing {
        weights: vec![1.0, 0.0],
        m: 1.0,
    };
    assert_eq!(
        AugMix::paper().mix(&input, &chains, &only_first),
        chains[0],
        "m = 1, w = e0 returns chain 0"
    );
}

#[test]
fn augmix_is_deterministic_per_seed() {
    let input = load("input.png");
    for aug in [AugMix::paper(), AugMix::reference()] {
        let a = aug.apply(&input, &mut Rng::new(7)).unwrap();
        assert_eq!(
            a,
            aug.apply(&input, &mut Rng::new(7)).unwrap(),
            "same seed, same image"
        );
        assert_ne!(
            a,
            aug.apply(&input, &mut Rng::new(8)).unwrap(),
            "another seed, another image"
        );
        assert_eq!(a.dimensions(), input.dimensions());
        let f = aug.apply_f32(&input, &mut Rng::new(7)).unwrap();
        assert_eq!(f.len(), 56 * 40 * 3);
        assert!(f.iter().all(|v| (0.0..=1.0).contains(v)));
    }
    // Resuming from a stored state continues the same stream.
    let mut rng = Rng::new(11);
    let aug = AugMix::paper();
    aug.apply(&input, &mut rng).unwrap();
    let mut resumed = Rng::from_state(rng.state()).unwrap();
    assert_eq!(
        aug.apply(&input, &mut rng).unwrap(),
        aug.apply(&input, &mut resumed).unwrap()
    );
}

#[test]
fn every_op_samples_and_keeps_the_size() {
    let input = load("input.png");
    let mut rng = Rng::new(3);
    for op in Op::ALL {
        assert_eq!(Op::from_name(op.name()).unwrap(), op);
        for severity in [1, 3, 10] {
            assert_eq!(
                op.apply(&input, severity, &mut rng).dimensions(),
                input.dimensions(),
                "{op:?}"
            );
        }
    }
    assert!(Op::from_name("brightness").is_err());
}

#[test]
fn mixing_weights_are_dirichlet_and_m_is_beta() {
    let aug = AugMix::paper();
    let mut rng = Rng::new(2024);
    let n = 20000;
    let (mut sum_m, mut sum_m2, mut sum_w0) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 0..n {
        let mix = aug.sample_mixing(&mut rng);
        assert_eq!(mix.weights.len(), 3);
        let total: f32 = mix.weights.iter().sum();
        assert!((total - 1.0).abs() < 1e-6, "weights sum to {total}");
        assert!(mix.weights.iter().all(|&w| (0.0..=1.0).contains(&w)));
        assert!((0.0..=1.0).contains(&mix.m));
        sum_m += mix.m as f64;
        sum_m2 += (mix.m as f64).powi(2);
        sum_w0 += mix.weights[0] as f64;
    }
    let (mean, var) = (
        sum_m / n as f64,
        sum_m2 / n as f64 - (sum_m / n as f64).powi(2),
    );
    // Beta(1, 1) = U(0, 1): mean 1/2, variance 1/12; Dirichlet(1, 1, 1): E[w0] = 1/3. Standard errors ~0.002.
    assert!((mean - 0.5).abs() < 0.01, "E[m] = {mean}");
    assert!((var - 1.0 / 12.0).abs() < 0.005, "Var[m] = {var}");
    assert!(
        (sum_w0 / n as f64 - 1.0 / 3.0).abs() < 0.01,
        "E[w0] = {}",
        sum_w0 / n as f64
    );
}

#[test]
fn rng_distributions() {
    let mut rng = Rng::new(1);
    let n = 40000;
    for shape in [0.5, 1.0, 3.0] {
        let xs: Vec<f64> = (0..n).map(|_| rng.gamma(shape)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            (mean - shape).abs() < 0.05 * shape.max(1.0),
            "gamma({shape}) mean {mean}"
        );
        assert!(
            (var - shape).abs() < 0.1 * shape.max(1.0),
            "gamma({shape}) variance {var}"
        );
    }
    let zs: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
    let mean = zs.iter().sum::<f64>() / n as f64;
    let var = zs.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / n as f64;
    assert!(
        mean.abs() < 0.02 && (var - 1.0).abs() < 0.03,
        "normal mean {mean}, variance {var}"
    );
    let mut counts = [0usize; 3];
    for _ in 0..30000 {
        counts[rng.int_range(1, 4) as usize - 1] += 1;
    }
    assert!(
        counts.iter().all(|&c| (9500..10500).contains(&c)),
        "U{{1,2,3}} counts {counts:?}"
    );
    let mut v: Vec<u32> = (0..50).collect();
    rng.shuffle(&mut v);
    let mut sorted = v.clone();
    sorted.sort();
    assert_eq!(sorted, (0..50).collect::<Vec<_>>());
    assert!(Rng::from_state([0; 4]).is_err());
    let json = serde_json::to_string(&rng).unwrap();
    let mut back: Rng = serde_json::from_str(&json).unwrap();
    assert_eq!(back.next_u64(), rng.next_u64());
}

/// No DINO-SD training op is an evaluation corruption or shares an atomic operation with one.
#[test]
fn training_ops_obey_the_corruption_rule() {
    assert_eq!(EVALUATION_CORRUPTIONS.len(), 18);
    let violations = rule_violations(&DINO_SD_OPS);
    assert!(
        violations.is_empty(),
        "training ops break the RoboDrive rule: {violations:?}"
    );
    assert!(rule_violations(&AugMix::paper().ops).is_empty());
    assert!(rule_violations(&AugMix::reference().ops).is_empty());
}

/// The rule check has teeth: posterize is color_quant, autocontrast is the linear part of contrast/dark/fog.
#[test]
fn rule_rejects_posterize_and_autocontrast() {
    let mut with_posterize = DINO_SD_OPS.to_vec();
    with_posterize.push(Op::Posterize);
    let v = rule_violations(&with_posterize);
    assert!(
        v.iter().any(|x| x.op == Op::Posterize
            && x.corruption == "color_quant"
            && x.atomic == Some(Atomic::BitQuantization)),
        "{v:?}"
    );
    let v = rule_violations(&[Op::Autocontrast]);
    for c in ["contrast", "dark", "fog"] {
        assert!(
            v.iter().any(|x| x.corruption == c),
            "autocontrast should collide with {c}: {v:?}"
        );
    }
    // Every atomic operation of a training op is absent from every corruption.
    for op in DINO_SD_OPS {
        for (name, parts) in EVALUATION_CORRUPTIONS {
            assert_ne!(op.name(), name);
            assert!(
                op.atomic_parts().iter().all(|a| !parts.contains(a)),
                "{op:?} vs {name}"
            );
        }
    }
}
