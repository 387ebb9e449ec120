//! Writes nuScenes v1.0 metadata tables for synthetic frames: the five that the loaders read
//! (`sample`, `sample_data`, `calibrated_sensor`, `ego_pose`, `sensor`) and the rest of the
//! thirteen that nuscenes-devkit's `NuScenes()` opens (`scene`, `log`, `map` with one record each
//! per data set; `attribute`, `category`, `instance`, `sample_annotation`, `visibility` empty).
//!
//! Each synthetic sample is its own scene of one key frame (prev/next empty). Calibrations are
//! kept in table form (quaternion, translation) and turned into matrices by the loader's own
//! [`rigid`], so what the synthesiser projects with is exactly what a reader reconstructs.

use super::io::write_atomic;
use super::nuscenes::{
    quat_wxyz, rigid, Calib, CalibratedSensorRec, EgoPoseRec, SampleDataRec, SampleRec, SensorRec,
};
use super::nuscenes_gt::create_parent;
use super::sample::Camera;
use super::synth::token;
use crate::error::Result;
use glam::{DMat3, DMat4};
use serde::Serialize;
use serde_json::json;
use std::path::Path;

/// The map raster named by the map table, relative to the data root.
pub const MAP_FILENAME: &str = "maps/synth.png";
pub const LIDAR_CHANNEL: &str = "LIDAR_TOP";

/// One sensor reading of a frame: its channel, time, calibration and file.
#[derive(Clone, Debug)]
struct Reading {
    channel: String,
    modality: &'static str,
    timestamp: i64,
    cs: CalibratedSensorRec,
    pose: EgoPoseRec,
    filename: String,
    size: (u32, u32),
}

/// The metadata of one synthetic sample, built as it is generated.
#[derive(Clone, Debug)]
pub struct FrameMeta {
    seed: u64,
    prefix: String,
    pub sample_token: String,
    pub scene_token: String,
    pub lidar_timestamp: i64,
    pub lidar_filename: String,
    /// Image paths relative to the data root, in ring order.
    pub camera_filenames: Vec<String>,
    readings: Vec<Reading>,
}

fn matrix_rows(k: &DMat3) -> Vec<Vec<f64>> {
    (0..3).map(|r| k.row(r).to_array().to_vec()).collect()
}

impl FrameMeta {
    pub fn new(
        seed: u64,
        prefix: &str,
        lidar_timestamp: i64,
        ego_to_global: DMat4,
        lidar_to_ego: DMat4,
    ) -> Self {
        let lidar_filename =
            format!("samples/{LIDAR_CHANNEL}/{prefix}__{LIDAR_CHANNEL}__{lidar_timestamp}.pcd.bin");
        let mut meta = FrameMeta {
            seed,
            prefix: prefix.to_string(),
            sample_token: token(seed, &format!("sample/{prefix}")),
            scene_token: token(seed, &format!("scene/{prefix}")),
            lidar_timestamp,
            lidar_filename: lidar_filename.clone(),
            camera_filenames: Vec::new(),
            readings: Vec::new(),
        };
        let cs = meta.calibrated(LIDAR_CHANNEL, lidar_to_ego, Vec::new());
        let pose = meta.pose(LIDAR_CHANNEL, lidar_timestamp, ego_to_global);
        let (channel, modality, size) = (LIDAR_CHANNEL.to_string(), "lidar", (0, 0));
        meta.readings.push(Reading {
            channel,
            modality,
            timestamp: lidar_timestamp,
            cs,
            pose,
            filename: lidar_filename,
            size,
        });
        meta
    }

    fn calibrated(
        &self,
        channel: &str,
        sensor_to_ego: DMat4,
        camera_intrinsic: Vec<Vec<f64>>,
    ) -> CalibratedSensorRec {
        let (rotation, translation) = quat_wxyz(sensor_to_ego);
        let token = token(
            self.seed,
            &format!("calibrated_sensor/{}/{channel}", self.prefix),
        );
        CalibratedSensorRec {
            token,
            sensor_token: sensor_token(self.seed, channel),
            translation,
            rotation,
            camera_intrinsic,
        }
    }

    fn pose(&self, channel: &str, timestamp: i64, ego_to_global: DMat4) -> EgoPoseRec {
        let (rotation, translation) = quat_wxyz(ego_to_global);
        EgoPoseRec {
            token: token(self.seed, &format!("ego_pose/{}/{channel}", self.prefix)),
            timestamp,
            rotation,
            translation,
        }
    }

    fn calib_of(r: &Reading, intrinsics: DMat3) -> Calib {
        Calib {
            intrinsics,
            sensor_to_ego: rigid(r.cs.rotation, r.cs.translation),
            ego_to_global: rigid(r.pose.rotation, r.pose.translation),
        }
    }

    /// The LiDAR calibration as a reader of the tables reconstructs it.
    pub fn lidar_calib(&self) -> Calib {
        Self::calib_of(&self.readings[0], DMat3::IDENTITY)
    }

    /// Adds a camera reading; returns its calibration as a reader reconstructs it.
    pub fn add_camera(
        &mut self,
        cam: Camera,
        timestamp: i64,
        calib: &Calib,
        width: u32,
        height: u32,
    ) -> Calib {
        let channel = cam.name();
        let filename = format!(
            "samples/{channel}/{}__{channel}__{timestamp}.jpg",
            self.prefix
        );
        let cs = self.calibrated(channel, calib.sensor_to_ego, matrix_rows(&calib.intrinsics));
        let pose = self.pose(channel, timestamp, calib.ego_to_global);
        let r = Reading {
            channel: channel.into(),
            modality: "camera",
            timestamp,
            cs,
            pose,
            filename: filename.clone(),
            size: (width, height),
        };
        let canonical = Self::calib_of(&r, calib.intrinsics);
        self.readings.push(r);
        self.camera_filenames.push(filename);
        canonical
    }

    /// The calibration of a camera added with [`FrameMeta::add_camera`].
    pub fn camera_calib(&self, cam: Camera, intrinsics: DMat3) -> Option<Calib> {
        self.readings
            .iter()
            .find(|r| r.channel == cam.name())
            .map(|r| Self::calib_of(r, intrinsics))
    }

    fn sample_data(&self, r: &Reading) -> SampleDataRec {
        let fileformat = if r.modality == "camera" { "jpg" } else { "pcd" };
        SampleDataRec {
            token: token(
                self.seed,
                &format!("sample_data/{}/{}", self.prefix, r.channel),
            ),
            sample_token: self.sample_token.clone(),
            ego_pose_token: r.pose.token.clone(),
            calibrated_sensor_token: r.cs.token.clone(),
            timestamp: r.timestamp,
            fileformat: fileformat.into(),
            is_key_frame: true,
            height: r.size.1,
            width: r.size.0,
            filename: r.filename.clone(),
            prev: String::new(),
            next: String::new(),
        }
    }
}

fn sensor_token(seed: u64, channel: &str) -> String {
    token(seed, &format!("sensor/{channel}"))
}

fn write_json<T: Serialize>(dir: &Path, table: &str, rows: &T) -> Result<()> {
    let path = dir.join(format!("{table}.json"));
    create_parent(&path)?;
    let text = serde_json::to_string_pretty(rows).expect("tables serialise");
    write_atomic(&path, text.as_bytes())
}

/// Writes the thirteen tables for `frames` into the version folder `dir`.
pub fn write_tables(dir: &Path, frames: &[FrameMeta]) -> Result<()> {
    let seed = frames.first().map_or(0, |f| f.seed);
    let readings = || {
        frames
            .iter()
            .flat_map(|f| f.readings.iter().map(move |r| (f, r)))
    };
    let samples: Vec<SampleRec> = frames
        .iter()
        .map(|f| SampleRec {
            token: f.sample_token.clone(),
            timestamp: f.lidar_timestamp,
            prev: String::new(),
            next: String::new(),
            scene_token: f.scene_token.clone(),
        })
        .collect();
    write_json(dir, "sample", &samples)?;
    write_json(
        dir,
        "sample_data",
        &readings()
            .map(|(f, r)| f.sample_data(r))
            .collect::<Vec<_>>(),
    )?;
    write_json(
        dir,
        "calibrated_sensor",
        &readings().map(|(_, r)| r.cs.clone()).collect::<Vec<_>>(),
    )?;
    write_json(
        dir,
        "ego_pose",
        &readings().map(|(_, r)| r.pose.clone()).collect::<Vec<_>>(),
    )?;
    let channels =
        std::iter::once((LIDAR_CHANNEL, "lidar")).chain(Camera::RING.map(|c| (c.name(), "camera")));
    let sensors: Vec<SensorRec> = channels
        .map(|(ch, m)| SensorRec {
            token: sensor_token(seed, ch),
            channel: ch.into(),
            modality: m.into(),
        })
        .collect();
    write_json(dir, "sensor", &sensors)?;
    write_devkit_extras(dir, frames, seed)
}

/// scene, log and map records, and the empty annotation tables, so that the devkit loads.
fn write_devkit_extras(dir: &Path, frames: &[FrameMeta], seed: u64) -> Result<()> {
    let log_token = token(seed, "log");
    let scenes: Vec<_> = frames
        .iter()
        .map(|f| {
            json!({"token": f.scene_token, "log_token": log_token, "nbr_samples": 1, "first_sample_token": f.sample_token,
                   "last_sample_token": f.sample_token, "name": f.prefix, "description": "dino-sd synthetic street"})
        })
        .collect();
    write_json(dir, "scene", &scenes)?;
    let log = json!([{"token": log_token, "logfile": format!("synth-s{seed}"), "vehicle": "synth",
                      "date_captured": "2018-08-01", "location": "synth"}]);
    write_json(dir, "log", &log)?;
    let map = json!([{"token": token(seed, "map"), "log_tokens": [log_token], "category": "semantic_prior", "filename": MAP_FILENAME}]);
    write_json(dir, "map", &map)?;
    for empty in [
        "attribute",
        "category",
        "instance",
        "sample_annotation",
        "visibility",
    ] {
        write_json(dir, empty, &Vec::<serde_json::Value>::new())?;
    }
    Ok(())
}
