//! Sparse depth ground truth from LIDAR_TOP: each key frame's cloud goes lidar -> ego (lidar time)
//! -> global -> ego (camera time) -> camera -> pixels, one float32 map per camera image.
//!
//! Two pixel rules, selected by [`PixelRule`]:
//! * `Round`, SurroundDepth `tools/export_gt_depth_nusc.py`: keep z > min_dist (default 0), pixel
//!   = round(u), round(v) (torch rounds half to even), keep 0 <= pixel <= size - 1.
//! * `Trunc`, nuscenes-devkit `NuScenesExplorer.map_pointcloud_to_image` (min_dist 1.0 there):
//!   keep z > min_dist and 1 < u < W - 1, 1 < v < H - 1 ("a margin of 1 pixel"), pixel = int(u),
//!   int(v) as callers index the returned points.
//!
//! In both a later point overwrites an earlier one (numpy/torch index assignment). The chain is
//! applied step by step as the devkit does, rounding the cloud to float32 after each rotation and
//! translation (its `PointCloud.points` array is float32), so `Trunc` pixels match it exactly.

use super::io::{image_size, write_npy};
use super::nuscenes::{read_pcd_bin, Calib, NuScenes};
use super::sample::{Camera, DepthMap};
use crate::error::{Error, Result};
use glam::{DMat3, DMat4, DVec3};
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelRule {
    Round,
    Trunc,
}

#[derive(Clone, Copy, Debug)]
pub struct ProjectRule {
    /// Points need camera z strictly greater than this.
    pub min_dist: f64,
    pub pixel: PixelRule,
}

impl ProjectRule {
    /// SurroundDepth's exporter.
    pub const SURROUNDDEPTH: ProjectRule = ProjectRule {
        min_dist: 0.0,
        pixel: PixelRule::Round,
    };
    /// nuscenes-devkit `map_pointcloud_to_image` defaults.
    pub const DEVKIT: ProjectRule = ProjectRule {
        min_dist: 1.0,
        pixel: PixelRule::Trunc,
    };
}

type P3 = [f32; 3];

fn rotate(p: P3, m: DMat3) -> P3 {
    (m * DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .as_vec3()
        .to_array()
}

fn translate(p: P3, t: DVec3) -> P3 {
    [
        (p[0] as f64 + t.x) as f32,
        (p[1] as f64 + t.y) as f32,
        (p[2] as f64 + t.z) as f32,
    ]
}

fn rot_trans(m: DMat4) -> (DMat3, DVec3) {
    (DMat3::from_mat4(m), m.w_axis.truncate())
}

/// Lidar-frame points (x, y, z first) into the camera frame, the devkit's four steps.
pub fn lidar_to_camera(points: &[[f32; 5]], lidar: &Calib, cam: &Calib) -> Vec<P3> {
    let (r1, t1) = rot_trans(lidar.sensor_to_ego);
    let (r2, t2) = rot_trans(lidar.ego_to_global);
    let (r3, t3) = rot_trans(cam.ego_to_global);
    let (r4, t4) = rot_trans(cam.sensor_to_ego);
    let (r3t, r4t) = (r3.transpose(), r4.transpose());
    points
        .iter()
        .map(|q| {
            let p = translate(rotate([q[0], q[1], q[2]], r1), t1);
            let p = translate(rotate(p, r2), t2);
            let p = rotate(translate(p, -t3), r3t);
            rotate(translate(p, -t4), r4t)
        })
        .collect()
}

/// Image coordinates (u, v) of a camera-frame point, float64 as the devkit's `view_points`.
pub fn pixel_of(k: &DMat3, p: P3) -> (f64, f64) {
    let q = *k * DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    (q.x / q.z, q.y / q.z)
}

/// The integer pixel a projected point lands in under `rule`, or None if it is dropped.
pub fn pixel_index(
    u: f64,
    v: f64,
    width: usize,
    height: usize,
    rule: PixelRule,
) -> Option<(usize, usize)> {
    let (w, h) = (width as f64, height as f64);
    match rule {
        PixelRule::Round => {
            let (ur, vr) = (u.round_ties_even(), v.round_ties_even());
            (ur >= 0.0 && ur <= w - 1.0 && vr >= 0.0 && vr <= h - 1.0)
                .then_some((ur as usize, vr as usize))
        }
        PixelRule::Trunc => {
            (u > 1.0 && u < w - 1.0 && v > 1.0 && v < h - 1.0).then_some((u as usize, v as usize))
        }
    }
}

/// Projects camera-frame points into a `width` x `height` depth map (later points overwrite).
pub fn splat(points: &[P3], k: &DMat3, width: usize, height: usize, rule: ProjectRule) -> DepthMap {
    let mut map = DepthMap::zeros(width, height);
    for &p in points {
        if (p[2] as f64) <= rule.min_dist {
            continue;
        }
        let (u, v) = pixel_of(k, p);
        if let Some((x, y)) = pixel_index(u, v, width, height, rule.pixel) {
            map.set(x, y, p[2]);
        }
    }
    map
}

/// The depth map of one camera of one sample.
pub fn project_cloud(
    points: &[[f32; 5]],
    lidar: &Calib,
    cam: &Calib,
    width: usize,
    height: usize,
    rule: ProjectRule,
) -> DepthMap {
    splat(
        &lidar_to_camera(points, lidar, cam),
        &cam.intrinsics,
        width,
        height,
        rule,
    )
}

/// Writes `out/<image filename>.npy` for the six cameras of each sample in `tokens` (all samples
/// when None). Map sizes are the images' own (read from their headers, within
/// [`super::io::MAX_IMAGE_PIXELS`]). Returns the file count.
pub fn export_gt(
    ns: &NuScenes,
    out: &Path,
    rule: ProjectRule,
    tokens: Option<&[String]>,
) -> Result<usize> {
    let all = ns.sample_tokens();
    let tokens = tokens.unwrap_or(&all);
    let mut written = 0;
    for token in tokens {
        let lidar_sd = ns.keyframe(token, "LIDAR_TOP")?;
        let points = read_pcd_bin(&ns.root.join(&lidar_sd.filename))?;
        let lidar = ns.calib(lidar_sd)?;
        for cam in Camera::RING {
            let sd = ns.keyframe(token, cam.name())?;
            let image = ns.root.join(&sd.filename);
            let (w, h) = image_size(&image)?;
            let map = project_cloud(
                &points,
                &lidar,
                &ns.calib(sd)?,
                w as usize,
                h as usize,
                rule,
            );
            let path = super::nuscenes::npy_path(out, &sd.filename);
            create_parent(&path)?;
            write_npy(&path, &map.data, &[map.height, map.width])?;
            written += 1;
        }
    }
    Ok(written)
}

pub fn create_parent(path: &Path) -> Result<()> {
    let dir = path.parent().expect("a file path has a parent");
    std::fs::create_dir_all(dir).map_err(|e| Error::BadFile {
        path: dir.display().to_string(),
        message: format!("cannot create folder: {e}"),
    })
}
