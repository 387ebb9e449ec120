//! Inference end to end: the library path the example takes (train a tiny model on synthetic
//! samples, save, load through the Predictor, predict six maps at an arbitrary size), the
//! `dino-sd infer` command on 100x61 images (every file at the input resolution, the 16-bit PNG equal
//! to the float depth in millimetres, the PLY header and point count), bad inputs refused before any
//! output is written, and the colour map's ends.

mod common;
use common::*;
use dino_sd::data::io::read_npy;
use dino_sd::data::sample::{Camera, DepthMap};
use dino_sd::data::synth::{frame, SynthConfig};
use dino_sd::infer::{Fit, InputSize};
use dino_sd::train::Trainer;
use dino_sd::viz::{colorize, depth_to_mm, turbo};
use dino_sd::{Error, Predictor};
use image::RgbImage;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Training size of the shared checkpoint (multiples of 14).
const TRAIN_W: u32 = 42;
const TRAIN_H: u32 = 28;

fn synth(width: u32, height: u32) -> SynthConfig {
    SynthConfig {
        width,
        height,
        azimuth_step_deg: 2.0,
        threads: 1,
        ..SynthConfig::new(3)
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dino-sd-infer-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Six 100x61 views of a synthetic scene (not multiples of 14).
fn views(index: usize) -> Vec<RgbImage> {
    frame(&synth(100, 61), index)
        .sample
        .views
        .into_iter()
        .map(|v| v.image)
        .collect()
}

/// A checkpoint of a tiny model trained two steps at 42x28, shared by the tests of this binary.
fn checkpoint() -> Option<&'static Path> {
    static CKPT: OnceLock<Option<PathBuf>> = OnceLock::new();
    CKPT.get_or_init(|| {
        let dev = dev()?;
        let path = tmp("ckpt").join("model.safetensors");
        train_tiny_checkpoint(dev, &synth(TRAIN_W, TRAIN_H), &path);
        Some(path)
    })
    .as_deref()
}

fn in_range(d: &DepthMap, lo: f32, hi: f32) -> bool {
    d.data
        .iter()
        .all(|&z| z.is_finite() && z >= lo * 0.999 && z <= hi * 1.001)
}

#[test]
fn predictor_from_checkpoint_predicts_at_the_input_size() {
    let (Some(dev), Some(ckpt)) = (dev(), checkpoint()) else {
        return;
    };
    let p = Predictor::from_checkpoint(dev, ckpt).unwrap();
    assert_eq!(
        p.input(),
        InputSize::Fixed {
            height: TRAIN_H as usize,
            width: TRAIN_W as usize
        },
        "the training size is the default"
    );
    assert_eq!(
        Trainer::resume(dev, ckpt).unwrap().input_size(),
        Some([TRAIN_H as usize, TRAIN_W as usize]),
        "resume keeps the recorded size"
    );
    let m = p.model().expect("a DINO-SD predictor");
    let (lo, hi) = (m.cfg.min_depth, m.cfg.max_depth);
    let v = views(7);
    let plain = p.predict(&v).unwrap();
    assert_eq!(plain.len(), 6);
    for d in &plain {
        assert_eq!((d.width, d.height), (100, 61));
        assert!(in_range(d, lo, hi), "depth outside [{lo}, {hi}]");
    }
    let p = p.with_flip_tta(true);
    assert!(p.predict(&v).unwrap().iter().all(|d| in_range(d, lo, hi)));
    // A square centre crop: 61x61 from column 19, zeros (invalid) outside it.
    let p = p
        .with_flip_tta(false)
        .with_fit(Fit::CentreCrop)
        .with_input(InputSize::fixed(28, 28).unwrap());
    let d = &p.predict(&v).unwrap()[0];
    assert_eq!((d.width, d.height), (100, 61));
    assert!(
        d.get(18, 30) == 0.0 && d.get(80, 30) == 0.0 && d.get(19, 0) > 0.0 && d.get(79, 60) > 0.0
    );
}

#[test]
fn predictor_refuses_wrong_view_counts_and_mixed_sizes() {
    let (Some(dev), Some(ckpt)) = (dev(), checkpoint()) else {
        return;
    };
    let p = Predictor::from_checkpoint(dev, ckpt).unwrap();
    let mut v = views(8);
    v.pop();
    let e = p.predict(&v).unwrap_err();
    assert!(matches!(e, Error::ViewCount { count: 5, .. }), "{e}");
    assert!(e.to_string().contains("CAM_BACK_RIGHT 100x61"), "{e}");
    v.push(RgbImage::new(90, 61));
    let e = p.predict(&v).unwrap_err().to_string();
    assert!(
        e.contains("share one image size") && e.contains("CAM_FRONT_RIGHT 90x61"),
        "{e}"
    );
}

/// Writes the six views as PNGs with nuScenes-style names (CAM_BACK in a subfolder).
fn write_views(dir: &Path, v: &[RgbImage]) -> Vec<PathBuf> {
    Camera::RING
        .iter()
        .zip(v)
        .map(|(c, img)| {
            let path = if *c == Camera::Back {
                dir.join(c.name()).join("n008__1533.png")
            } else {
                dir.join(format!("n008__{}__1533.png", c.name()))
            };
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            img.save(&path).unwrap();
            path
        })
        .collect()
}

fn infer(args: &[&str]) -> std::process::Output {
    dino_sd_output(&[&["infer"][..], args].concat())
}

/// Parses a binary PLY header: (vertex count, header length in bytes).
fn ply_header(bytes: &[u8]) -> (usize, usize) {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("no end_header")
        + 11;
    let header = std::str::from_utf8(&bytes[..end]).unwrap();
    assert!(
        header.starts_with("ply\nformat binary_little_endian 1.0\n"),
        "{header}"
    );
    for p in [
        "property float x",
        "property float z",
        "property uchar red",
        "property uchar blue",
    ] {
        assert!(header.contains(p), "{header}");
    }
    let n = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    (n, end)
}

#[test]
fn infer_command_writes_every_file_at_the_input_resolution() {
    let Some(ckpt) = checkpoint() else { return };
    let root = tmp("cli-ok");
    write_views(&root.join("in"), &views(9));
    let out = root.join("out");
    let o = infer(&[
        "--weights",
        ckpt.to_str().unwrap(),
        "--dir",
        root.join("in").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--ply",
        "--ply-stride",
        "3",
        "--flip-tta",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut valid = 0;
    for c in Camera::RING {
        let png = image::open(out.join(format!("{}_depth.png", c.name()))).unwrap();
        assert!(
            matches!(png, image::DynamicImage::ImageLuma16(_)),
            "{}: not 16-bit grey",
            c.name()
        );
        let png = png.to_luma16();
        let (depth, shape) = read_npy(&out.join(format!("{}_depth.npy", c.name()))).unwrap();
        assert_eq!((png.dimensions(), shape), ((100, 61), vec![61, 100]));
        for (mm, z) in png.pixels().zip(&depth) {
            assert_eq!(mm.0[0], depth_to_mm(*z), "png {} mm vs npy {z} m", mm.0[0]);
        }
        let color = image::open(out.join(format!("{}_color.png", c.name()))).unwrap();
        assert_eq!(
            (color.width(), color.height(), color.color()),
            (100, 61, image::ColorType::Rgb8)
        );
        valid += (0..61)
            .step_by(3)
            .flat_map(|v| (0..100).step_by(3).map(move |u| (u, v)))
            .filter(|&(u, v)| depth[v * 100 + u] > 0.0)
            .count();
    }
    let ply = std::fs::read(out.join("points.ply")).unwrap();
    let (n, header) = ply_header(&ply);
    assert_eq!(n, valid);
    assert_eq!(n, 6 * 34 * 21, "every depth is valid with a resize fit");
    assert_eq!(ply.len(), header + 15 * n);
    let leftovers: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with('.') && n != ".dino-sd.lock")
        .collect();
    // The folder's lock file stays (data::outdir); nothing else hidden may.
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// A calibration file in the simple form: the nominal rig for 200x122 images, so that the
/// 100x61 inputs exercise the intrinsics scaling.
fn write_calib(path: &Path) {
    let rig = dino_sd::infer::calib::RigCalib::nominal(200, 122);
    let mut obj = serde_json::Map::new();
    for (c, cal) in Camera::RING.iter().zip(&rig.cameras) {
        let entry = serde_json::json!({
            "intrinsics": cal.intrinsics.transpose().to_cols_array_2d(),
            "cam_to_ego": cal.cam_to_ego.transpose().to_cols_array_2d(),
            "image_size": [200, 122],
        });
        obj.insert(c.name().to_string(), entry);
    }
    std::fs::write(path, serde_json::Value::Object(obj).to_string()).unwrap();
}

#[test]
fn infer_command_crops_and_reads_a_calibration_file() {
    let Some(ckpt) = checkpoint() else { return };
    let root = tmp("cli-calib");
    let paths = write_views(&root.join("in"), &views(11));
    let list: Vec<&str> = paths.iter().map(|p| p.to_str().unwrap()).collect();
    let calib = root.join("calib.json");
    write_calib(&calib);
    let out = root.join("out");
    let args = [
        "--weights",
        ckpt.to_str().unwrap(),
        "--images",
        &list.join(","),
        "--out",
        out.to_str().unwrap(),
    ];
    let extra = [
        "--ply",
        "--ply-stride",
        "1",
        "--calib",
        calib.to_str().unwrap(),
        "--crop",
        "--input-size",
        "28x28",
    ];
    let o = infer(&[&args[..], &extra[..]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // A 61x61 centre crop of each 100x61 view: only its pixels have depth and become points.
    let (depth, _) = read_npy(&out.join("CAM_FRONT_depth.npy")).unwrap();
    assert_eq!(depth.iter().filter(|&&z| z > 0.0).count(), 61 * 61);
    let (n, _) = ply_header(&std::fs::read(out.join("points.ply")).unwrap());
    assert_eq!(n, 6 * 61 * 61);
    std::fs::remove_dir_all(&root).unwrap();
}

/// Runs `infer` expecting a failure that mentions every `needles` and writes nothing.
fn refused(root: &Path, args: &[&str], needles: &[&str]) {
    let out = root.join("out");
    let mut all = args.to_vec();
    all.extend(["--out", out.to_str().unwrap()]);
    let o = infer(&all);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} succeeded");
    for n in needles {
        assert!(err.contains(n), "{args:?}: error lacks {n:?}:\n{err}");
    }
    assert!(!out.exists(), "{args:?}: the output folder was created");
}

#[test]
fn infer_command_refuses_bad_inputs_before_writing() {
    let Some(ckpt) = checkpoint() else { return };
    let ckpt = ckpt.to_str().unwrap();
    let root = tmp("cli-bad");
    let paths = write_views(&root.join("in"), &views(10));
    let list = |p: &[PathBuf]| {
        p.iter()
            .map(|p| p.to_str().unwrap())
            .collect::<Vec<_>>()
            .join(",")
    };
    refused(
        &root,
        &["--weights", ckpt, "--images", &list(&paths[..5])],
        &["needs 6", "got 5"],
    );
    let mixed = root.join("mixed.png");
    RgbImage::new(90, 61).save(&mixed).unwrap();
    let mut m = paths.clone();
    m[3] = mixed.clone();
    refused(
        &root,
        &["--weights", ckpt, "--images", &list(&m)],
        &["share one image size", "mixed.png) 90x61", "CAM_FRONT ("],
    );
    let broken = root.join("broken.png");
    std::fs::write(&broken, b"\x89PNG\r\n\x1a\nnot really").unwrap();
    m[3] = broken;
    refused(
        &root,
        &["--weights", ckpt, "--images", &list(&m)],
        &["broken.png", "not a readable image"],
    );
    // A safetensors file without the dino_sd metadata (e.g. a DINOv2 download), and not even that.
    let foreign = root.join("dinov2.safetensors");
    let t =
        safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1], &[0u8; 4]).unwrap();
    std::fs::write(&foreign, safetensors::serialize([("w", t)], None).unwrap()).unwrap();
    refused(
        &root,
        &[
            "--weights",
            foreign.to_str().unwrap(),
            "--images",
            &list(&paths),
        ],
        &["dinov2.safetensors", "not a dino-sd checkpoint"],
    );
    refused(
        &root,
        &[
            "--weights",
            mixed.to_str().unwrap(),
            "--images",
            &list(&paths),
        ],
        &["mixed.png", "not a safetensors file"],
    );
    let calib = root.join("calib.json");
    std::fs::write(&calib, r#"{"CAM_FRONT": {"intrinsics": [[1,0,0],[0,1,0],[0,0,1]], "cam_to_ego": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}"#).unwrap();
    refused(
        &root,
        &[
            "--weights",
            ckpt,
            "--images",
            &list(&paths),
            "--ply",
            "--calib",
            calib.to_str().unwrap(),
        ],
        &["calib.json", "no entry for CAM_FRONT_LEFT"],
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn colour_map_ends_near_red_far_dark_blue_invalid_black() {
    assert_eq!(turbo(0.0), [48, 18, 59], "Google's turbo_srgb_bytes[0]");
    assert_eq!(turbo(1.0), [122, 4, 3], "Google's turbo_srgb_bytes[255]");
    let d = DepthMap::from_vec(4, 1, vec![2.0, 50.0, 0.0, 1000.0]);
    let img = colorize(&d, 2.0, 50.0);
    assert_eq!(
        img.get_pixel(0, 0).0,
        turbo(1.0),
        "min depth is the red end"
    );
    assert_eq!(
        img.get_pixel(1, 0).0,
        turbo(0.0),
        "max depth is the blue end"
    );
    assert_eq!(img.get_pixel(2, 0).0, [0, 0, 0], "invalid is black");
    assert_eq!(img.get_pixel(3, 0).0, turbo(0.0), "beyond max clamps");
}

/// A `Predictor` is `Send + Sync`: one moved into a worker thread fed through a channel, and one
/// shared by two threads predicting at the same time through an `Arc`, give the maps a predictor
/// gives on this thread.
#[test]
fn predictors_work_from_other_threads() {
    let Some(dev) = dev() else { return };
    let Some(ckpt) = checkpoint() else { return };
    let direct = Predictor::from_checkpoint(dev, ckpt)
        .unwrap()
        .predict(&views(5))
        .unwrap();
    let same = |got: &[DepthMap], who: &str| {
        assert_eq!(got.len(), 6, "{who}");
        for (a, b) in got.iter().zip(&direct) {
            assert_eq!((a.width, a.height), (b.width, b.height), "{who}");
            let err = a
                .data
                .iter()
                .zip(&b.data)
                .map(|(x, y)| (x - y).abs())
                .fold(0f32, f32::max);
            assert!(err <= 1e-5, "{who}: depth differs by {err} m");
        }
    };

    let owned = Predictor::from_checkpoint(dev, ckpt).unwrap();
    let (frames, inbox) = std::sync::mpsc::channel::<Vec<RgbImage>>();
    let worker = std::thread::spawn(move || {
        inbox
            .into_iter()
            .map(|v| owned.predict(&v).unwrap())
            .collect::<Vec<_>>()
    });
    for _ in 0..2 {
        frames.send(views(5)).unwrap();
    }
    drop(frames);
    let answered = worker.join().unwrap();
    assert_eq!(answered.len(), 2);
    for a in &answered {
        same(a, "worker thread");
    }

    let shared = std::sync::Arc::new(Predictor::from_checkpoint(dev, ckpt).unwrap());
    let start = std::sync::Arc::new(std::sync::Barrier::new(2));
    let threads: Vec<_> = (0..2)
        .map(|_| {
            let (p, start) = (shared.clone(), start.clone());
            std::thread::spawn(move || {
                start.wait();
                (0..2)
                    .map(|_| p.predict(&views(5)).unwrap())
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for t in threads {
        for a in t.join().unwrap() {
            same(&a, "shared predictor");
        }
    }
}

/// `infer --data` runs a whole split through one model: every sample's six depth maps under
/// OUT/<token>/, equal to a direct prediction of that sample, and a summary with samples/s.
#[test]
fn infer_data_runs_a_whole_split() {
    let Some(dev) = dev() else { return };
    let Some(ckpt) = checkpoint() else { return };
    let root = tmp("infer-data");
    let mut sc = synth(84, 56);
    sc.azimuth_step_deg = 4.0;
    dino_sd::data::synth::write_dataset(&sc, &root, 5, Default::default()).unwrap();
    let out = tmp("infer-data-out");
    let o = infer(&[
        "--weights",
        ckpt.to_str().unwrap(),
        "--data",
        root.to_str().unwrap(),
        "--split",
        "val",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    let ds = dino_sd::data::dataset::SurroundDataset::open(&root, "val", None).unwrap();
    assert!(!ds.tokens.is_empty());
    assert_eq!(line["samples"], ds.tokens.len());
    assert!(line["samples_per_s"].as_f64().unwrap() > 0.0);
    let pred = Predictor::from_checkpoint(dev, ckpt).unwrap();
    for (i, token) in ds.tokens.iter().enumerate() {
        let views: Vec<RgbImage> = ds
            .sample(i)
            .unwrap()
            .views
            .into_iter()
            .map(|v| v.image)
            .collect();
        let want = pred.predict(&views).unwrap();
        for (cam, d) in Camera::RING.iter().zip(&want) {
            let (data, shape) =
                read_npy(&out.join(token).join(format!("{}_depth.npy", cam.name()))).unwrap();
            assert_eq!(shape, vec![d.height, d.width]);
            let err = data
                .iter()
                .zip(&d.data)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(err <= 1e-5, "{token} {}: {err} m", cam.name());
        }
    }
    let bad = infer(&[
        "--weights",
        ckpt.to_str().unwrap(),
        "--data",
        root.join("missing").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("missing"));
    std::fs::remove_dir_all(&root).ok();
    std::fs::remove_dir_all(&out).ok();
}

/// Constants (ImageNet statistics, the cross-view neighbour indices and sine positions, the
/// interpolation tables) are uploaded once per device: a second prediction at the same size
/// uploads its pixels and nothing else, in every attention mode.
#[test]
fn a_second_prediction_uploads_only_its_pixels() {
    use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
    use dino_sd::model::mdpt::AttentionMode;
    let Some(_) = dev() else { return };
    // A device of its own: the shared one counts the other tests' uploads too.
    let dev = dino_sd::Device::new().unwrap();
    let views: Vec<RgbImage> = (0..6)
        .map(|i| {
            RgbImage::from_fn(70, 42, |x, y| {
                image::Rgb([(x * 3 + i) as u8, (y * 5) as u8, 90])
            })
        })
        .collect();
    for attention in [
        AttentionMode::Adjacent,
        AttentionMode::SelfJoint,
        AttentionMode::Reference,
    ] {
        let cfg = DinoSdConfig {
            attention,
            normalize: true,
            ..DinoSdConfig::tiny()
        };
        let p = Predictor::new(&dev, DinoSd::fresh(&dev, &cfg, 3).unwrap()).with_flip_tta(true);
        let first = p.predict(&views).unwrap();
        let before = dev.counters().uploads;
        let second = p.predict(&views).unwrap();
        let uploads = dev.counters().uploads - before;
        assert_eq!(
            uploads, 1,
            "{attention:?}: the second prediction made {uploads} uploads"
        );
        assert_eq!(
            first, second,
            "{attention:?}: cached constants changed the prediction"
        );
    }
}

/// The flip-TTA fusion on the device against PackNet's `post_process_inv_depth` written out on
/// the host: the mean inside, the mirrored prediction at the left border, the plain one at the
/// right.
#[test]
fn flip_fusion_matches_packnet_post_process_inv_depth() {
    use dino_sd::infer::fit::{flip_mask, fuse_flipped};
    let Some(dev) = dev() else { return };
    let (n, h, w) = (2, 3, 41);
    let d = rand_range(31, n * h * w, 0.1, 1.0);
    let d_flip = rand_range(32, n * h * w, 0.1, 1.0);
    let up = |v: &[f32]| dino_sd::Tensor::from_slice(dev, v, &[n, 1, h, w]).unwrap();
    let got = fuse_flipped(&up(&d), &up(&d_flip))
        .unwrap()
        .to_vec()
        .unwrap();
    // PackNet: inv_depth_hat = flip_lr(inv_depth_flipped); mask from linspace(0, 1, W);
    // mask_hat * d + mask * d_hat + (1 - mask - mask_hat) * (d + d_hat) / 2.
    let mask: Vec<f64> = (0..w)
        .map(|i| 1.0 - (20.0 * (i as f64 / (w - 1) as f64 - 0.05)).clamp(0.0, 1.0))
        .collect();
    let mut want = Vec::new();
    for r in 0..n * h {
        for c in 0..w {
            let a = d[r * w + c] as f64;
            let b = d_flip[r * w + (w - 1 - c)] as f64;
            let (m, m_hat) = (mask[c], mask[w - 1 - c]);
            want.push(m_hat * a + m * b + (1.0 - m - m_hat) * 0.5 * (a + b));
        }
    }
    assert_close("flip fusion", &got, &want, Tol::ELEMENTWISE);
    let m = flip_mask(w);
    assert_eq!((m[0], m[w / 2], m[w - 1]), (1.0, 0.0, 0.0));
}
