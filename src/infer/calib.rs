//! The six cameras' calibration, for back-projecting predicted depth into one ego-frame cloud.
//!
//! A calibration file is a JSON object with one entry per camera channel (`CAM_FRONT`,
//! `CAM_FRONT_LEFT`, `CAM_BACK_LEFT`, `CAM_BACK`, `CAM_BACK_RIGHT`, `CAM_FRONT_RIGHT`), each in
//! either of two forms:
//!
//! * simple: `{"intrinsics": [[fx, s, cx], [0, fy, cy], [0, 0, 1]], "cam_to_ego": [[r00, r01, r02, tx],
//!   [r10, r11, r12, ty], [r20, r21, r22, tz], [0, 0, 0, 1]]}`, both row-major; `cam_to_ego` maps
//!   camera coordinates (x right, y down, z forward) to the ego frame (x forward, y left, z up);
//! * nuScenes: the camera's `calibrated_sensor` record as in `calibrated_sensor.json`:
//!   `{"translation": [x, y, z], "rotation": [w, x, y, z], "camera_intrinsic": [[...], [...], [...]]}`
//!   (other keys such as `token` and `sensor_token` are ignored).
//!
//! Either form may add `"image_size": [width, height]`, the image size the intrinsics are in pixels
//! of; images of another size get the intrinsics scaled to them (with pixel centres at integer
//! coordinates: f' = f s, c' = (c + 0.5) s - 0.5). Without it the intrinsics are taken to be for
//! the images as given. Without a file, [`RigCalib::nominal`] is the nuScenes layout of
//! `data::synth_rig`: the `Camera::yaw_deg` yaws, mount positions from v1.0 calibration, and
//! intrinsics from the 70 degree (CAM_BACK 110 degree) horizontal fields of view at the image size.

use crate::data::sample::Camera;
use crate::data::synth_rig;
use crate::error::{Error, Result};
use glam::{DMat3, DMat4};
use serde::Deserialize;
use std::path::Path;

/// One camera: intrinsics (and the image size they are for, if known) and camera-to-ego.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalib {
    pub intrinsics: DMat3,
    pub cam_to_ego: DMat4,
    /// (width, height) the intrinsics refer to; None: whatever size the images have.
    pub image_size: Option<(u32, u32)>,
}

impl CameraCalib {
    /// The intrinsics for a `width` x `height` image.
    pub fn intrinsics_for(&self, width: u32, height: u32) -> DMat3 {
        let Some((cw, ch)) = self.image_size.filter(|&s| s != (width, height)) else {
            return self.intrinsics;
        };
        let (sx, sy) = (width as f64 / cw as f64, height as f64 / ch as f64);
        let k = self.intrinsics.transpose().to_cols_array_2d(); // rows
        let rows = [
            [k[0][0] * sx, k[0][1] * sx, (k[0][2] + 0.5) * sx - 0.5],
            [k[1][0], k[1][1] * sy, (k[1][2] + 0.5) * sy - 0.5],
            [0.0, 0.0, 1.0],
        ];
        DMat3::from_cols_array_2d(&rows).transpose()
    }
}

/// The six cameras in [`Camera::RING`] order.
#[derive(Clone, Debug, PartialEq)]
pub struct RigCalib {
    pub cameras: Vec<CameraCalib>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SimpleEntry {
    intrinsics: [[f64; 3]; 3],
    cam_to_ego: [[f64; 4]; 4],
    #[serde(default)]
    image_size: Option<[u32; 2]>,
}

#[derive(Deserialize)]
struct NuScenesEntry {
    camera_intrinsic: [[f64; 3]; 3],
    rotation: [f64; 4],
    translation: [f64; 3],
    #[serde(default)]
    image_size: Option<[u32; 2]>,
}

fn bad(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::BadFile {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

/// A row-major 4x4 checked to be rigid: last row (0, 0, 0, 1), rotation orthonormal, det +1.
fn rigid_rows(rows: [[f64; 4]; 4]) -> std::result::Result<DMat4, String> {
    let m = DMat4::from_cols_array_2d(&rows).transpose();
    if rows[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!(
            "cam_to_ego's last row is {:?}, not [0, 0, 0, 1]; write the matrix row by row",
            rows[3]
        ));
    }
    let r = DMat3::from_mat4(m);
    let err = (r * r.transpose() - DMat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0f64, |a, v| a.max(v.abs()));
    if err > 1e-3 || r.determinant() < 0.0 {
        return Err(format!(
            "cam_to_ego's 3x3 part is not a rotation (|R R^T - I| = {err:.2e}, det {:.3})",
            r.determinant()
        ));
    }
    Ok(m)
}

/// Bound on the magnitude of an intrinsics entry, in pixels: far beyond any camera (a 100 MP
/// sensor behind a 1000 mm lens has f near 3e5), and small enough that rescaling to any image
/// size stays finite.
const MAX_PIXELS: f64 = 1e7;

/// Pinhole intrinsics, row-major, checked: last row (0, 0, 1), positive focal lengths, entries
/// within [`MAX_PIXELS`].
fn intrinsic_rows(k: [[f64; 3]; 3]) -> std::result::Result<DMat3, String> {
    let bounded = k.iter().flatten().all(|v| v.abs() <= MAX_PIXELS);
    if k[2] != [0.0, 0.0, 1.0] || !(k[0][0] > 0.0 && k[1][1] > 0.0) || !bounded {
        return Err(format!(
            "intrinsics {k:?} are not a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 \
             and entries within {MAX_PIXELS:e} pixels"
        ));
    }
    Ok(DMat3::from_cols_array_2d(&k).transpose())
}

/// `image_size` as (width, height), both sides at least one pixel.
fn image_size(s: Option<[u32; 2]>) -> std::result::Result<Option<(u32, u32)>, String> {
    match s {
        Some([w, h]) if w == 0 || h == 0 => Err(format!(
            "image_size [{w}, {h}] has an empty side; give the [width, height] the intrinsics are for"
        )),
        s => Ok(s.map(|[w, h]| (w, h))),
    }
}

/// A nuScenes (w, x, y, z) rotation with translation, refused when the quaternion has no length.
fn quaternion_rigid(q: [f64; 4], t: [f64; 3]) -> std::result::Result<DMat4, String> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm > 1e-6 && norm.is_finite()) {
        return Err(format!(
            "rotation {q:?} is not a (w, x, y, z) unit quaternion"
        ));
    }
    Ok(crate::data::nuscenes::rigid(q, t))
}

fn parse_entry(cam: Camera, v: &serde_json::Value) -> std::result::Result<CameraCalib, String> {
    let named = |m: String| format!("{}: {m}", cam.name());
    if v.get("intrinsics").is_some() {
        let e: SimpleEntry = serde_json::from_value(v.clone()).map_err(|e| named(e.to_string()))?;
        return Ok(CameraCalib {
            intrinsics: intrinsic_rows(e.intrinsics).map_err(named)?,
            cam_to_ego: rigid_rows(e.cam_to_ego).map_err(named)?,
            image_size: image_size(e.image_size).map_err(named)?,
        });
    }
    if v.get("camera_intrinsic").is_some() {
        let e: NuScenesEntry =
            serde_json::from_value(v.clone()).map_err(|e| named(e.to_string()))?;
        return Ok(CameraCalib {
            intrinsics: intrinsic_rows(e.camera_intrinsic).map_err(named)?,
            cam_to_ego: quaternion_rigid(e.rotation, e.translation).map_err(named)?,
            image_size: image_size(e.image_size).map_err(named)?,
        });
    }
    Err(format!(
        "{}: needs either \"intrinsics\" and \"cam_to_ego\" (simple form) or \"camera_intrinsic\", \"rotation\" and \"translation\" (a nuScenes calibrated_sensor record)",
        cam.name()
    ))
}

impl RigCalib {
    /// The nominal nuScenes layout for `width` x `height` images.
    pub fn nominal(width: u32, height: u32) -> RigCalib {
        let cameras = Camera::RING
            .iter()
            .map(|&c| CameraCalib {
                intrinsics: synth_rig::intrinsics(c, width, height),
                cam_to_ego: synth_rig::cam_to_ego(c),
                image_size: Some((width, height)),
            })
            .collect();
        RigCalib { cameras }
    }

    /// Reads a calibration file in either form (module docs); every camera must be present.
    pub fn from_file(path: &Path) -> Result<RigCalib> {
        let text = crate::data::io::read_text_bounded(
            path,
            crate::data::io::MAX_CONFIG_BYTES,
            "the calibration",
        )?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(path, format!("not JSON: {e}")))?;
        let obj = value.as_object().ok_or_else(|| {
            bad(
                path,
                "a calibration file is a JSON object with one entry per camera (CAM_FRONT, ...)",
            )
        })?;
        let missing: Vec<&str> = Camera::RING
            .iter()
            .map(|c| c.name())
            .filter(|n| !obj.contains_key(*n))
            .collect();
        if !missing.is_empty() {
            let present: Vec<&String> = obj.keys().collect();
            return Err(bad(
                path,
                format!(
                    "no entry for {} (entries present: {present:?})",
                    missing.join(", ")
                ),
            ));
        }
        let cameras = Camera::RING
            .iter()
            .map(|&c| parse_entry(c, &obj[c.name()]))
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|m| bad(path, m))?;
        Ok(RigCalib { cameras })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_forms_give_the_same_camera() {
        let m = synth_rig::cam_to_ego(Camera::FrontLeft);
        let rows = m.transpose().to_cols_array_2d();
        let simple = serde_json::json!({"intrinsics": [[100.0, 0.0, 50.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]], "cam_to_ego": rows});
        let (q, t) = crate::data::nuscenes::quat_wxyz(m);
        let nusc = serde_json::json!({"token": "x", "camera_intrinsic": [[100.0, 0.0, 50.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]], "rotation": q, "translation": t});
        let a = parse_entry(Camera::FrontLeft, &simple).unwrap();
        let b = parse_entry(Camera::FrontLeft, &nusc).unwrap();
        assert_eq!(a.intrinsics, b.intrinsics);
        assert!(a.cam_to_ego.abs_diff_eq(b.cam_to_ego, 1e-9));
        assert_eq!(a.intrinsics.col(2).x, 50.0);
    }

    #[test]
    fn transposed_extrinsics_and_unknown_forms_are_refused() {
        let rows = synth_rig::cam_to_ego(Camera::Front).to_cols_array_2d(); // columns: transposed
        let e = parse_entry(
            Camera::Front,
            &serde_json::json!({"intrinsics": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "cam_to_ego": rows}),
        );
        assert!(e.unwrap_err().contains("last row"));
        let e = parse_entry(Camera::Back, &serde_json::json!({"K": 1})).unwrap_err();
        assert!(
            e.contains("CAM_BACK") && e.contains("camera_intrinsic"),
            "{e}"
        );
    }

    #[test]
    fn intrinsics_scale_with_pixel_centres() {
        let c = CameraCalib {
            intrinsics: synth_rig::intrinsics(Camera::Front, 200, 100),
            cam_to_ego: DMat4::IDENTITY,
            image_size: Some((200, 100)),
        };
        let k = c.intrinsics_for(100, 50);
        let k0 = c.intrinsics;
        assert!((k.col(0).x - k0.col(0).x / 2.0).abs() < 1e-12);
        assert!((k.col(2).x - ((k0.col(2).x + 0.5) / 2.0 - 0.5)).abs() < 1e-12);
        assert_eq!(c.intrinsics_for(200, 100), k0);
    }
}
