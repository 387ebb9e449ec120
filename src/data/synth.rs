//! The synthetic surround data set: one random street per sample (seeded), rendered by the six
//! nuScenes-layout cameras with exact z-depth (dense ground truth), swept by a 32-beam roof LiDAR
//! whose float32 cloud, projected with SurroundDepth's exporter rule, is the sparse ground truth.
//! The ego car moves between the LiDAR and camera timestamps, as in nuScenes.
//!
//! Written layout under DIR (SurroundDepth's nuScenes layout):
//! * `samples/CAM_*/NAME.jpg`, `samples/LIDAR_TOP/NAME.pcd.bin`
//! * `depth/samples/CAM_*/NAME.npy` sparse, `depth_dense/samples/CAM_*/NAME.npy` dense (H, W) f32
//! * `v1.0-synth/*.json` the nuScenes tables, `maps/` (the devkit opens the map table)
//! * `datasets/nusc/{train,val}.txt` split lists of sample tokens

use super::io::{write_atomic, write_npy};
use super::nuscenes::{npy_path, pcd_bin_bytes, Calib};
use super::nuscenes_gt::{create_parent, project_cloud, ProjectRule};
use super::nuscenes_write::{write_tables, FrameMeta};
use super::sample::{Camera, SurroundSample, View};
use super::synth_layout::street;
use super::synth_rig::{self as rig, EgoMotion, PlacedCamera};
use super::synth_scene::{Rng, Scene};
use crate::error::{Error, Result};
use glam::{DMat4, DQuat, DVec3};
use std::path::Path;

/// The version folder name written (the devkit takes any `--version`).
pub const VERSION: &str = "v1.0-synth";
/// First LiDAR timestamp, microseconds (mid-2018 like nuScenes v1.0); samples are 20 s apart.
const T0_US: i64 = 1_533_000_000_000_000;
const SAMPLE_SPACING_US: i64 = 20_000_000;

#[derive(Clone, Debug)]
pub struct SynthConfig {
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// LiDAR azimuth resolution in degrees (HDL-32E at 20 Hz: about 0.33).
    pub azimuth_step_deg: f64,
    pub threads: usize,
}

impl SynthConfig {
    /// 532x294 (DINO-SD's input size), 0.2 degree azimuth step, all cores.
    pub fn new(seed: u64) -> Self {
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        SynthConfig {
            width: 532,
            height: 294,
            seed,
            azimuth_step_deg: 0.2,
            threads,
        }
    }
}

/// One generated sample with everything the writers need.
pub struct SynthFrame {
    pub index: usize,
    pub meta: FrameMeta,
    pub sample: SurroundSample,
    pub points: Vec<[f32; 5]>,
    pub scene: Scene,
    /// Street-to-global transform of this sample's street.
    pub global_from_street: DMat4,
}

/// A 32-hex-digit token from the seed and a label (deterministic, unique per label).
pub fn token(seed: u64, label: &str) -> String {
    let h = label.bytes().fold(seed ^ 0x5EED, |h, b| {
        super::synth_scene::splitmix(h ^ b as u64)
    });
    format!(
        "{:016x}{:016x}",
        h,
        super::synth_scene::splitmix(h ^ 0xA5A5)
    )
}

fn ego_motion(rng: &mut Rng, ego_y: f64) -> EgoMotion {
    let speed = if rng.chance(0.2) {
        0.0
    } else {
        rng.range(3.0, 14.0)
    };
    EgoMotion {
        x: 0.0,
        y: ego_y,
        yaw: rng.range(-0.03, 0.03),
        speed,
        yaw_rate: rng.range(-0.15, 0.15),
    }
}

fn global_from_street(rng: &mut Rng) -> DMat4 {
    let t = DVec3::new(rng.range(300.0, 2000.0), rng.range(300.0, 2000.0), 0.0);
    DMat4::from_rotation_translation(DQuat::from_rotation_z(rng.range(-3.1, 3.1)), t)
}

/// Generates sample `index` of the data set of `cfg.seed`.
pub fn frame(cfg: &SynthConfig, index: usize) -> SynthFrame {
    let mut rng = Rng::new(cfg.seed.wrapping_mul(1_000_003).wrapping_add(index as u64));
    let layout = street(&mut rng);
    let motion = ego_motion(&mut rng, layout.ego_y);
    let g = global_from_street(&mut rng);
    let street_from_lidar = motion.street_from_ego(0) * rig::lidar_to_ego();
    let points = rig::lidar_sweep(
        &layout.scene,
        street_from_lidar,
        cfg.azimuth_step_deg,
        cfg.threads,
    );
    let prefix = format!("synth-s{}-{index:04}", cfg.seed);
    let lidar_time = T0_US + index as i64 * SAMPLE_SPACING_US;
    let mut meta = FrameMeta::new(
        cfg.seed,
        &prefix,
        lidar_time,
        g * motion.street_from_ego(0),
        rig::lidar_to_ego(),
    );
    let lidar_calib = meta.lidar_calib();
    let mut views = Vec::with_capacity(6);
    for cam in Camera::RING {
        let dt = rig::camera_offset_us(cam);
        let k = rig::intrinsics(cam, cfg.width, cfg.height);
        let cam_to_ego = rig::cam_to_ego(cam);
        let placed = PlacedCamera::new(
            motion.street_from_ego(dt) * cam_to_ego,
            k,
            cfg.width,
            cfg.height,
        );
        let (image, dense) = rig::render_view(&layout.scene, &placed, cfg.threads);
        let calib = Calib {
            intrinsics: k,
            sensor_to_ego: cam_to_ego,
            ego_to_global: g * motion.street_from_ego(dt),
        };
        let (w, h) = (cfg.width as usize, cfg.height as usize);
        let calib = meta.add_camera(cam, lidar_time + dt, &calib, cfg.width, cfg.height);
        let depth = project_cloud(
            &points,
            &lidar_calib,
            &calib,
            w,
            h,
            ProjectRule::SURROUNDDEPTH,
        );
        let cam_to_ego = calib.sensor_to_ego;
        views.push(View {
            camera: cam,
            image,
            intrinsics: k,
            cam_to_ego,
            depth,
            dense_depth: Some(dense),
        });
    }
    let sample = SurroundSample {
        token: meta.sample_token.clone(),
        views,
    };
    SynthFrame {
        index,
        meta,
        sample,
        points,
        scene: layout.scene,
        global_from_street: g,
    }
}

/// Which depth files to write.
#[derive(Clone, Copy, Debug)]
pub struct WriteOptions {
    pub depth: bool,
    pub jpeg_quality: u8,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            depth: true,
            jpeg_quality: 95,
        }
    }
}

/// Generates and writes `n` samples under `out`; returns the sample tokens in order.
pub fn write_dataset(
    cfg: &SynthConfig,
    out: &Path,
    n: usize,
    opts: WriteOptions,
) -> Result<Vec<String>> {
    let mut metas = Vec::with_capacity(n);
    for index in 0..n {
        let f = frame(cfg, index);
        write_frame(out, &f, opts)?;
        metas.push(f.meta);
    }
    write_tables(&out.join(VERSION), &metas)?;
    write_map(out)?;
    let tokens: Vec<String> = metas.iter().map(|m| m.sample_token.clone()).collect();
    write_splits(out, &tokens)?;
    Ok(tokens)
}

/// The images, the cloud and the ground truth of one frame.
pub fn write_frame(out: &Path, f: &SynthFrame, opts: WriteOptions) -> Result<()> {
    let lidar_path = out.join(&f.meta.lidar_filename);
    create_parent(&lidar_path)?;
    write_atomic(&lidar_path, &pcd_bin_bytes(&f.points))?;
    for (view, filename) in f.sample.views.iter().zip(&f.meta.camera_filenames) {
        let path = out.join(filename);
        create_parent(&path)?;
        write_atomic(&path, &jpeg(&view.image, opts.jpeg_quality, &path)?)?;
        if !opts.depth {
            continue;
        }
        for (root, map) in [
            ("depth", Some(&view.depth)),
            ("depth_dense", view.dense_depth.as_ref()),
        ] {
            let Some(map) = map else { continue };
            let p = npy_path(&out.join(root), filename);
            create_parent(&p)?;
            write_npy(&p, &map.data, &[map.height, map.width])?;
        }
    }
    Ok(())
}

fn jpeg(img: &image::RgbImage, quality: u8, path: &Path) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality)
        .encode_image(img)
        .map_err(|e| Error::BadFile {
            path: path.display().to_string(),
            message: format!("cannot encode JPEG: {e}"),
        })?;
    Ok(buf)
}

/// A 1x1 map raster: the devkit's `NuScenes()` opens each map record's file.
fn write_map(out: &Path) -> Result<()> {
    let path = out.join(super::nuscenes_write::MAP_FILENAME);
    create_parent(&path)?;
    super::io::save_image(
        &path,
        &image::DynamicImage::ImageLuma8(image::GrayImage::new(1, 1)),
    )
}

/// Last fifth (at least one) of the samples is val, the rest train (SurroundDepth's
/// `datasets/nusc/{train,val}.txt` hold one sample token a line).
pub fn write_splits(out: &Path, tokens: &[String]) -> Result<()> {
    let n_val = ((tokens.len() as f64 * 0.2).round() as usize)
        .max(1)
        .min(tokens.len());
    let (train, val) = tokens.split_at(tokens.len() - n_val);
    let dir = out.join("datasets").join("nusc");
    for (name, list) in [("train.txt", train), ("val.txt", val)] {
        let p = dir.join(name);
        create_parent(&p)?;
        let text: String = list.iter().map(|t| format!("{t}\n")).collect();
        write_atomic(&p, text.as_bytes())?;
    }
    Ok(())
}
