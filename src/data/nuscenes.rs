//! Readers for nuScenes as SurroundDepth uses it: the v1.0 metadata tables (`sample`,
//! `sample_data`, `calibrated_sensor`, `ego_pose`, `sensor`) for intrinsics, extrinsics and poses,
//! the images under `samples/CAM_*/`, the ground truth `depth/samples/CAM_*/<name>.npy`
//! (SurroundDepth), the split lists (one sample token a line, as SurroundDepth's
//! `datasets/nusc/{train,val}.txt`), LIDAR_TOP `.pcd.bin` clouds, and the RoboDrive layout
//! `<root>/<corruption>/samples/CAM_*/<name>.jpg`.
//!
//! Rotations are nuScenes quaternions (w, x, y, z); transforms are 4x4 rigid `DMat4`.

use super::io::{read_npy, read_rgb, stays_inside};
use super::sample::{Camera, DepthMap, SurroundSample, View};
use crate::error::{Error, Result};
use glam::{DMat3, DMat4, DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SampleRec {
    pub token: String,
    pub timestamp: i64,
    pub prev: String,
    pub next: String,
    pub scene_token: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SampleDataRec {
    pub token: String,
    pub sample_token: String,
    pub ego_pose_token: String,
    pub calibrated_sensor_token: String,
    pub timestamp: i64,
    pub fileformat: String,
    pub is_key_frame: bool,
    pub height: u32,
    pub width: u32,
    pub filename: String,
    pub prev: String,
    pub next: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CalibratedSensorRec {
    pub token: String,
    pub sensor_token: String,
    pub translation: [f64; 3],
    /// (w, x, y, z).
    pub rotation: [f64; 4],
    /// 3x3 row-major; empty for non-cameras.
    pub camera_intrinsic: Vec<Vec<f64>>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EgoPoseRec {
    pub token: String,
    pub timestamp: i64,
    pub rotation: [f64; 4],
    pub translation: [f64; 3],
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SensorRec {
    pub token: String,
    pub channel: String,
    pub modality: String,
}

/// A rigid transform from a nuScenes (w, x, y, z) quaternion and a translation.
pub fn rigid(rotation: [f64; 4], translation: [f64; 3]) -> DMat4 {
    let [w, x, y, z] = rotation;
    DMat4::from_rotation_translation(
        DQuat::from_xyzw(x, y, z, w).normalize(),
        DVec3::from_array(translation),
    )
}

/// The (w, x, y, z) quaternion and translation of a rigid transform.
pub fn quat_wxyz(m: DMat4) -> ([f64; 4], [f64; 3]) {
    let (_, q, t) = m.to_scale_rotation_translation();
    ([q.w, q.x, q.y, q.z], t.to_array())
}

/// Camera calibration and pose of one `sample_data` record.
#[derive(Clone, Debug)]
pub struct Calib {
    pub intrinsics: DMat3,
    /// Sensor to ego at the record's timestamp.
    pub sensor_to_ego: DMat4,
    /// Ego to global at the record's timestamp.
    pub ego_to_global: DMat4,
}

/// The metadata tables of one version folder, indexed by token.
pub struct NuScenes {
    pub root: PathBuf,
    pub version: String,
    pub samples: Vec<SampleRec>,
    pub sample_data: HashMap<String, SampleDataRec>,
    pub calibrated_sensor: HashMap<String, CalibratedSensorRec>,
    pub ego_pose: HashMap<String, EgoPoseRec>,
    pub sensor: HashMap<String, SensorRec>,
    /// sample token -> channel -> key-frame sample_data token.
    keyframe_data: HashMap<String, HashMap<String, String>>,
}

fn bad(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::BadFile {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

fn load_table<T: for<'de> Deserialize<'de>>(dir: &Path, name: &str) -> Result<Vec<T>> {
    let path = dir.join(format!("{name}.json"));
    let text = crate::data::io::read_text_bounded(
        &path,
        crate::data::io::MAX_TABLE_BYTES,
        &format!("table {name}"),
    )?;
    serde_json::from_str(&text).map_err(|e| bad(&path, format!("not a nuScenes {name} table: {e}")))
}

/// Checks that no two records of table `name` share a token.
fn check_unique<'a>(dir: &Path, name: &str, tokens: impl Iterator<Item = &'a str>) -> Result<()> {
    let mut seen = HashSet::new();
    match tokens.into_iter().find(|t| !seen.insert(*t)) {
        Some(t) => Err(bad(
            &dir.join(format!("{name}.json")),
            format!("two records have the token {t:?}; re-export the tables"),
        )),
        None => Ok(()),
    }
}

/// Table `name` of `dir` by token.
fn load_indexed<T: for<'de> Deserialize<'de>>(
    dir: &Path,
    name: &str,
    token: impl Fn(&T) -> &str,
) -> Result<HashMap<String, T>> {
    let rows: Vec<T> = load_table(dir, name)?;
    check_unique(dir, name, rows.iter().map(&token))?;
    Ok(rows
        .into_iter()
        .map(|r| (token(&r).to_string(), r))
        .collect())
}

/// The single `v1.0-*` folder under `root` (or the one named).
pub fn version_dir(root: &Path, version: Option<&str>) -> Result<String> {
    if let Some(v) = version {
        return Ok(v.to_string());
    }
    let entries = std::fs::read_dir(root)
        .map_err(|e| bad(root, format!("cannot list the data root: {e}")))?;
    let mut found: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("sample_data.json").is_file())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(bad(root, "no version folder (v1.0-*/ with sample_data.json) here; pass --root the nuScenes data root")),
        _ => Err(bad(root, format!("several version folders {found:?}; choose one with --version"))),
    }
}

impl NuScenes {
    pub fn open(root: &Path, version: Option<&str>) -> Result<Self> {
        let version = version_dir(root, version)?;
        let dir = root.join(&version);
        let mut samples: Vec<SampleRec> = load_table(&dir, "sample")?;
        check_unique(&dir, "sample", samples.iter().map(|s| s.token.as_str()))?;
        samples.sort_by_key(|s| s.timestamp);
        let mut ns = NuScenes {
            root: root.to_path_buf(),
            version,
            samples,
            sample_data: load_indexed(&dir, "sample_data", |r: &SampleDataRec| &r.token)?,
            calibrated_sensor: load_indexed(
                &dir,
                "calibrated_sensor",
                |r: &CalibratedSensorRec| &r.token,
            )?,
            ego_pose: load_indexed(&dir, "ego_pose", |r: &EgoPoseRec| &r.token)?,
            sensor: load_indexed(&dir, "sensor", |r: &SensorRec| &r.token)?,
            keyframe_data: HashMap::new(),
        };
        ns.check_sample_chain()?;
        ns.check_filenames()?;
        ns.index_keyframes()?;
        Ok(ns)
    }

    /// Every `sample_data` filename is relative and stays under the data root, so that no later
    /// join with the root (or a corruption folder) reads outside it.
    fn check_filenames(&self) -> Result<()> {
        match self
            .sample_data
            .values()
            .find(|sd| !stays_inside(&sd.filename))
        {
            None => Ok(()),
            Some(sd) => Err(Error::BadFile {
                path: self.table_path("sample_data"),
                message: format!(
                    "record {:?} has filename {:?}, which leaves the data root (absolute, empty or \
                     with `..`); filenames are relative to the root, as samples/CAM_FRONT/NAME.jpg",
                    sd.token, sd.filename
                ),
            }),
        }
    }

    /// The `sample` table's prev/next links: every link names a record, and following `next` from
    /// each scene's first sample (empty `prev`) reaches every sample exactly once.
    fn check_sample_chain(&self) -> Result<()> {
        let links: HashMap<&str, (&str, &str)> = self
            .samples
            .iter()
            .map(|s| (s.token.as_str(), (s.prev.as_str(), s.next.as_str())))
            .collect();
        let dangling = self.samples.iter().flat_map(|s| [&s.prev, &s.next]);
        if let Some(t) = dangling
            .filter(|t| !t.is_empty())
            .find(|t| !links.contains_key(t.as_str()))
        {
            return Err(self.missing("sample", t));
        }
        let looped = |t: &str, why: &str| Error::BadFile {
            path: self.table_path("sample"),
            message: format!("the prev/next chain of sample {t:?} {why}; re-export the tables"),
        };
        let mut seen = HashSet::new();
        for (&head, _) in links.iter().filter(|(_, (prev, _))| prev.is_empty()) {
            let mut t = head;
            while !t.is_empty() {
                if !seen.insert(t) {
                    return Err(looped(t, "loops or branches: `next` reaches it twice"));
                }
                t = links[t].1;
            }
        }
        match links.keys().find(|t| !seen.contains(*t)) {
            Some(t) => Err(looped(
                t,
                "is a loop: no scene start (empty `prev`) leads to it",
            )),
            None => Ok(()),
        }
    }

    fn table_path(&self, table: &str) -> String {
        self.root
            .join(&self.version)
            .join(format!("{table}.json"))
            .display()
            .to_string()
    }

    fn missing(&self, table: &str, token: &str) -> Error {
        Error::MissingRecord {
            path: self.table_path(table),
            table: table.into(),
            token: token.into(),
        }
    }

    /// As the devkit's reverse index: each key frame's sample_data under its sensor channel.
    fn index_keyframes(&mut self) -> Result<()> {
        let mut map: HashMap<String, HashMap<String, String>> = HashMap::new();
        for sd in self.sample_data.values().filter(|sd| sd.is_key_frame) {
            let channel = self.channel(sd)?.to_string();
            map.entry(sd.sample_token.clone())
                .or_default()
                .insert(channel, sd.token.clone());
        }
        self.keyframe_data = map;
        Ok(())
    }

    pub fn channel(&self, sd: &SampleDataRec) -> Result<&str> {
        let cs = self.calibrated(sd)?;
        let s = self
            .sensor
            .get(&cs.sensor_token)
            .ok_or_else(|| self.missing("sensor", &cs.sensor_token))?;
        Ok(&s.channel)
    }

    fn calibrated(&self, sd: &SampleDataRec) -> Result<&CalibratedSensorRec> {
        let t = &sd.calibrated_sensor_token;
        self.calibrated_sensor
            .get(t)
            .ok_or_else(|| self.missing("calibrated_sensor", t))
    }

    /// Whether sample `token` has key frames in the tables.
    pub fn has_sample(&self, token: &str) -> bool {
        self.keyframe_data.contains_key(token)
    }

    /// Sample tokens in timestamp order.
    pub fn sample_tokens(&self) -> Vec<String> {
        self.samples.iter().map(|s| s.token.clone()).collect()
    }

    /// The key-frame sample_data of `channel` in sample `token`.
    pub fn keyframe(&self, token: &str, channel: &str) -> Result<&SampleDataRec> {
        let sd = self.keyframe_data.get(token).and_then(|m| m.get(channel));
        let sd = sd.ok_or_else(|| self.missing("sample_data", &format!("{token}/{channel}")))?;
        Ok(&self.sample_data[sd])
    }

    pub fn calib(&self, sd: &SampleDataRec) -> Result<Calib> {
        let cs = self.calibrated(sd)?;
        let pose = self
            .ego_pose
            .get(&sd.ego_pose_token)
            .ok_or_else(|| self.missing("ego_pose", &sd.ego_pose_token))?;
        let k = &cs.camera_intrinsic;
        let intrinsics = match k.len() {
            0 => DMat3::IDENTITY,
            3 if k.iter().all(|r| r.len() == 3) => DMat3::from_cols_array_2d(&[
                [k[0][0], k[1][0], k[2][0]],
                [k[0][1], k[1][1], k[2][1]],
                [k[0][2], k[1][2], k[2][2]],
            ]),
            _ => {
                return Err(self.bad_record(
                    "calibrated_sensor",
                    &cs.token,
                    format!("camera_intrinsic {k:?} is neither empty (non-camera) nor 3x3"),
                ))
            }
        };
        for (table, token, q) in [
            ("calibrated_sensor", &cs.token, cs.rotation),
            ("ego_pose", &pose.token, pose.rotation),
        ] {
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm > 1e-6 && norm.is_finite()) {
                let m = format!("rotation {q:?} is not a (w, x, y, z) unit quaternion");
                return Err(self.bad_record(table, token, m));
            }
        }
        Ok(Calib {
            intrinsics,
            sensor_to_ego: rigid(cs.rotation, cs.translation),
            ego_to_global: rigid(pose.rotation, pose.translation),
        })
    }

    fn bad_record(&self, table: &str, token: &str, what: String) -> Error {
        Error::BadFile {
            path: self.table_path(table),
            message: format!("record {token:?}: {what}; re-export the tables"),
        }
    }

    /// Loads one sample's six views: images from `image_root` (the data root, or a RoboDrive
    /// corruption folder), ground truth from `depth_root/<filename>.npy` when given
    /// (SurroundDepth: `data/nuscenes/depth`); a missing depth file is an error naming it.
    pub fn load_sample(
        &self,
        token: &str,
        image_root: &Path,
        depth_root: Option<&Path>,
        dense_root: Option<&Path>,
    ) -> Result<SurroundSample> {
        let mut views = Vec::with_capacity(6);
        for cam in Camera::RING {
            let sd = self.keyframe(token, cam.name())?;
            let calib = self.calib(sd)?;
            let image = read_rgb(&image_root.join(&sd.filename))?;
            // Sized by the decoded image, not by the table's declared width and height.
            let (w, h) = (image.width() as usize, image.height() as usize);
            let depth = match depth_root {
                Some(d) => read_depth(&npy_path(d, &sd.filename))?,
                None => DepthMap::zeros(w, h),
            };
            let dense_depth = dense_root
                .map(|d| read_depth(&npy_path(d, &sd.filename)))
                .transpose()?;
            views.push(View {
                camera: cam,
                image,
                intrinsics: calib.intrinsics,
                cam_to_ego: calib.sensor_to_ego,
                depth,
                dense_depth,
            });
        }
        let sample = SurroundSample {
            token: token.to_string(),
            views,
        };
        sample.validate()?;
        Ok(sample)
    }
}

/// `root/<filename without .jpg>.npy`, SurroundDepth's `filename[:-4] + '.npy'`.
pub fn npy_path(root: &Path, image_filename: &str) -> PathBuf {
    let stem = image_filename
        .rsplit_once('.')
        .map_or(image_filename, |(s, _)| s);
    root.join(format!("{stem}.npy"))
}

/// A 2-D float `.npy` as a depth map.
pub fn read_depth(path: &Path) -> Result<DepthMap> {
    let (data, shape) = read_npy(path)?;
    match shape[..] {
        [h, w] => Ok(DepthMap::from_vec(w, h, data)),
        _ => Err(bad(
            path,
            format!("depth must be a 2-D (H, W) array, found shape {shape:?}"),
        )),
    }
}

/// A split list: one sample token a line, blank lines ignored.
pub fn read_split(path: &Path) -> Result<Vec<String>> {
    let text = crate::data::io::read_text_bounded(
        path,
        crate::data::io::MAX_TABLE_BYTES,
        "the split list",
    )?;
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect())
}

/// A LIDAR_TOP `.pcd.bin`: float32 (x, y, z, intensity, ring) a point in the lidar frame. An
/// empty cloud, a partial point or a non-finite value is an error.
pub fn read_pcd_bin(path: &Path) -> Result<Vec<[f32; 5]>> {
    let b = std::fs::read(path).map_err(|e| bad(path, format!("cannot read point cloud: {e}")))?;
    if b.is_empty() || b.len() % 20 != 0 {
        return Err(bad(
            path,
            format!(
                "{} bytes is not a whole, non-zero number of 5-float32 points (truncated?); re-export the cloud",
                b.len()
            ),
        ));
    }
    let points: Vec<[f32; 5]> = b
        .chunks_exact(20)
        .map(|p| {
            std::array::from_fn(|i| f32::from_le_bytes(p[4 * i..4 * i + 4].try_into().unwrap()))
        })
        .collect();
    if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(bad(
            path,
            format!(
                "point {i} (x, y, z, intensity, ring) = {:?} is not finite; the cloud is corrupt, re-export it",
                points[i]
            ),
        ));
    }
    Ok(points)
}

pub fn pcd_bin_bytes(points: &[[f32; 5]]) -> Vec<u8> {
    bytemuck::cast_slice::<[f32; 5], u8>(points).to_vec()
}

/// Corruption folders of a RoboDrive root (`<root>/<corruption>/samples/`), sorted.
pub fn robodrive_corruptions(root: &Path) -> Result<Vec<String>> {
    let entries = std::fs::read_dir(root)
        .map_err(|e| bad(root, format!("cannot list the RoboDrive root: {e}")))?;
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("samples").is_dir())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    Ok(names)
}

/// The images of one RoboDrive corruption, per camera, sorted by file name.
pub fn robodrive_images(root: &Path, corruption: &str) -> Result<Vec<(Camera, Vec<PathBuf>)>> {
    let mut out = Vec::with_capacity(6);
    for cam in Camera::RING {
        let dir = root.join(corruption).join("samples").join(cam.name());
        let entries = std::fs::read_dir(&dir)
            .map_err(|e| bad(&dir, format!("cannot list camera folder: {e}")))?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| is_image(p))
            .collect();
        files.sort();
        out.push((cam, files));
    }
    Ok(out)
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref(),
        Some("jpg" | "jpeg" | "png")
    )
}
