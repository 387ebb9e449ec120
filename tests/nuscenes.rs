//! The nuScenes readers and the LiDAR ground-truth export: against the official nuscenes-devkit
//! (golden maps from tools/check_nuscenes_gt.py on tests/fixtures/nuscenes/), against what `synth`
//! wrote, the loader round trip, the RoboDrive layout, and the sample validation messages.

use dino_sd::data::io::read_npy;
use dino_sd::data::nuscenes::{
    read_depth, read_split, robodrive_corruptions, robodrive_images, NuScenes,
};
use dino_sd::data::sample::{Camera, DepthMap};
use dino_sd::data::synth::{frame, write_dataset, SynthConfig, WriteOptions};
use std::path::{Path, PathBuf};
use std::process::Command;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/nuscenes");

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dino-sd-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn nuscenes_gt(root: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "nuscenes-gt",
        "--root",
        root.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args(&args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "nuscenes-gt failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The devkit's projected points (int u, int v, depth) as a map, later points overwriting.
fn golden_map(path: &Path, width: usize, height: usize) -> (DepthMap, usize) {
    let (rows, shape) = read_npy(path).unwrap();
    assert_eq!(shape[1], 3, "{}", path.display());
    let mut map = DepthMap::zeros(width, height);
    for r in rows.chunks_exact(3) {
        map.set(r[0] as usize, r[1] as usize, r[2]);
    }
    (map, shape[0])
}

#[test]
fn devkit_style_maps_match_nuscenes_devkit() {
    let out = tmp("devkit-gt");
    nuscenes_gt(
        Path::new(FIXTURE),
        &out,
        &["--min-dist", "1", "--pixel", "trunc"],
    );
    let ns = NuScenes::open(Path::new(FIXTURE), None).unwrap();
    let (mut files, mut points, mut pixels, mut worst) = (0, 0, 0, 0.0f64);
    for token in ns.sample_tokens() {
        for cam in Camera::RING {
            let sd = ns.keyframe(&token, cam.name()).unwrap();
            let name = Path::new(&sd.filename)
                .file_stem()
                .unwrap()
                .to_str()
                .unwrap();
            let (want, n) = golden_map(
                &Path::new(FIXTURE)
                    .join("golden")
                    .join(format!("{name}.npy")),
                sd.width as usize,
                sd.height as usize,
            );
            let got = read_depth(&dino_sd::data::nuscenes::npy_path(&out, &sd.filename)).unwrap();
            assert_eq!((got.width, got.height), (want.width, want.height));
            for (i, (g, w)) in got.data.iter().zip(&want.data).enumerate() {
                let (u, v) = (i % got.width, i / got.width);
                assert_eq!(
                    *g > 0.0,
                    *w > 0.0,
                    "{name} pixel ({u},{v}): got {g}, devkit {w}"
                );
                let rel = ((g - w).abs() / w.max(1e-6)) as f64;
                assert!(
                    rel <= 1e-4 || *w == 0.0,
                    "{name} pixel ({u},{v}): got {g}, devkit {w}"
                );
                worst = worst.max(if *w > 0.0 { rel } else { 0.0 });
            }
            files += 1;
            points += n;
            pixels += want.valid_count();
        }
    }
    println!("devkit: {files} maps, {points} projected points, {pixels} pixels identical in position, max rel depth diff {worst:.2e}");
    assert!(pixels > 1000);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn nuscenes_gt_reproduces_the_sparse_ground_truth_synth_wrote() {
    let root = tmp("gt-repro");
    let cfg = SynthConfig {
        width: 160,
        height: 96,
        azimuth_step_deg: 0.5,
        ..SynthConfig::new(9)
    };
    write_dataset(&cfg, &root, 2, WriteOptions::default()).unwrap();
    let out = tmp("gt-repro-out");
    nuscenes_gt(&root, &out, &[]);
    let ns = NuScenes::open(&root, None).unwrap();
    let mut n = 0;
    for token in ns.sample_tokens() {
        for cam in Camera::RING {
            let sd = ns.keyframe(&token, cam.name()).unwrap();
            let a = read_depth(&dino_sd::data::nuscenes::npy_path(&out, &sd.filename)).unwrap();
            let b = read_depth(&dino_sd::data::nuscenes::npy_path(
                &root.join("depth"),
                &sd.filename,
            ))
            .unwrap();
            assert_eq!(a, b, "{}", sd.filename);
            n += a.valid_count();
        }
    }
    println!("nuscenes-gt == synth depth/: 12 maps, {n} pixels, bit-identical");
    let split = read_split(&root.join("datasets/nusc/val.txt")).unwrap();
    let one = tmp("gt-one");
    nuscenes_gt(&root, &one, &["--samples", &split[0]]);
    let count = std::fs::read_dir(one.join("samples/CAM_FRONT"))
        .unwrap()
        .count();
    assert_eq!(count, 1, "--samples TOKEN exports only that sample");
    for d in [root, out, one] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// PSNR of two 8-bit images in dB.
fn psnr(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    let se: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum();
    10.0 * (255.0f64.powi(2) / (se / a.as_raw().len() as f64)).log10()
}

#[test]
fn loader_round_trips_what_synth_writes() {
    let root = tmp("roundtrip");
    let cfg = SynthConfig {
        width: 128,
        height: 72,
        azimuth_step_deg: 0.5,
        ..SynthConfig::new(13)
    };
    let tokens = write_dataset(&cfg, &root, 2, WriteOptions::default()).unwrap();
    let ns = NuScenes::open(&root, None).unwrap();
    assert_eq!(ns.sample_tokens(), tokens);
    let train = read_split(&root.join("datasets/nusc/train.txt")).unwrap();
    let val = read_split(&root.join("datasets/nusc/val.txt")).unwrap();
    assert_eq!([train, val].concat(), tokens);
    let mut min_psnr = f64::INFINITY;
    for (i, token) in tokens.iter().enumerate() {
        let want = frame(&cfg, i).sample;
        let got = ns
            .load_sample(
                token,
                &root,
                Some(&root.join("depth")),
                Some(&root.join("depth_dense")),
            )
            .unwrap();
        for (g, w) in got.views.iter().zip(&want.views) {
            assert_eq!(g.camera, w.camera);
            assert_eq!(g.intrinsics, w.intrinsics, "{:?}", g.camera);
            assert!(
                g.cam_to_ego.abs_diff_eq(w.cam_to_ego, 1e-12),
                "{:?}: {} vs {}",
                g.camera,
                g.cam_to_ego,
                w.cam_to_ego
            );
            assert_eq!(g.depth, w.depth);
            assert_eq!(g.dense_depth, w.dense_depth);
            min_psnr = min_psnr.min(psnr(&g.image, &w.image));
        }
    }
    println!("round trip: intrinsics and GT exact, extrinsics to 1e-12, JPEG images >= {min_psnr:.1} dB PSNR");
    assert!(min_psnr > 30.0);
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn robodrive_layout_is_readable() {
    let root = tmp("robodrive");
    for corruption in ["fog", "snow"] {
        for cam in Camera::RING {
            let src = Path::new(FIXTURE).join("samples").join(cam.name());
            let dst = root.join(corruption).join("samples").join(cam.name());
            std::fs::create_dir_all(&dst).unwrap();
            for e in std::fs::read_dir(&src).unwrap() {
                let p = e.unwrap().path();
                std::fs::copy(&p, dst.join(p.file_name().unwrap())).unwrap();
            }
        }
    }
    assert_eq!(robodrive_corruptions(&root).unwrap(), ["fog", "snow"]);
    let images = robodrive_images(&root, "fog").unwrap();
    assert!(images.iter().all(|(_, files)| files.len() == 2));
    let ns = NuScenes::open(Path::new(FIXTURE), None).unwrap();
    let sample = ns
        .load_sample(&ns.sample_tokens()[0], &root.join("fog"), None, None)
        .unwrap();
    assert_eq!(sample.views[0].image.dimensions(), (160, 96));
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn validation_lists_views_and_sizes() {
    let cfg = SynthConfig {
        width: 64,
        height: 48,
        azimuth_step_deg: 2.0,
        ..SynthConfig::new(1)
    };
    let mut s = frame(&cfg, 0).sample;
    s.views[3].image = image::RgbImage::new(32, 48);
    let e = s.validate().unwrap_err().to_string();
    assert!(
        e.contains("CAM_BACK 32x48") && e.contains("CAM_FRONT 64x48"),
        "{e}"
    );
    s.views.pop();
    let e = s.validate().unwrap_err().to_string();
    assert!(
        e.contains("got 5") && e.contains("CAM_BACK_RIGHT 64x48"),
        "{e}"
    );
}

#[test]
fn bad_inputs_name_the_file() {
    let e = NuScenes::open(Path::new("/nonexistent-root"), None)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("/nonexistent-root"), "{e}");
    let dir = tmp("badpcd");
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("x.pcd.bin");
    std::fs::write(&p, [0u8; 21]).unwrap();
    let e = dino_sd::data::nuscenes::read_pcd_bin(&p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.pcd.bin") && e.contains("truncated"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
