//! A fused, coloured point cloud of the six views in the ego frame, as binary little-endian PLY
//! (`x y z` float32 metres, `red green blue` uint8: 15 bytes a point), which MeshLab, CloudCompare,
//! Open3D and Blender read.
//!
//! Back-projection: pixel (u, v) with integer coordinates at pixel centres (the nuScenes / OpenCV
//! convention the renderer and ground-truth exporter use) and z-depth z goes to the camera point
//! z K^-1 (u, v, 1) (camera x right, y down, z forward), then through camera-to-ego to the ego frame
//! (x forward, y left, z up).

use crate::data::io::write_atomic;
use crate::data::sample::DepthMap;
use crate::error::Result;
use glam::{DMat3, DMat4, DVec3};
use image::RgbImage;
use std::path::Path;

/// One coloured point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    pub xyz: [f32; 3],
    pub rgb: [u8; 3],
}

/// What one view contributes: its depth, the image colouring it (same size) and its calibration.
pub struct CloudView<'a> {
    pub depth: &'a DepthMap,
    pub image: &'a RgbImage,
    /// Pinhole K in pixels of `depth`.
    pub intrinsics: DMat3,
    pub cam_to_ego: DMat4,
}

/// Points of every `stride`-th pixel in both directions with a valid depth, in the ego frame.
pub fn back_project(view: &CloudView, stride: usize) -> Vec<Point> {
    let (d, img) = (view.depth, view.image);
    assert_eq!(
        (d.width, d.height),
        (img.width() as usize, img.height() as usize),
        "depth {}x{} and image {}x{} must match",
        d.width,
        d.height,
        img.width(),
        img.height()
    );
    let stride = stride.max(1);
    let k_inv = view.intrinsics.inverse();
    let mut out = Vec::with_capacity(d.width.div_ceil(stride) * d.height.div_ceil(stride));
    for v in (0..d.height).step_by(stride) {
        for u in (0..d.width).step_by(stride) {
            let z = d.get(u, v);
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let cam = k_inv * DVec3::new(u as f64, v as f64, 1.0) * z as f64;
            let p = view.cam_to_ego.transform_point3(cam);
            out.push(Point {
                xyz: [p.x as f32, p.y as f32, p.z as f32],
                rgb: img.get_pixel(u as u32, v as u32).0,
            });
        }
    }
    out
}

/// The PLY header for `n` points.
pub fn ply_header(n: usize) -> String {
    format!(
        "ply\nformat binary_little_endian 1.0\ncomment dino-sd fused surround depth, ego frame (x forward, y left, z up), metres\n\
         element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
}

/// The whole file: header, then 15 bytes a point.
pub fn ply_bytes(points: &[Point]) -> Vec<u8> {
    let mut out = ply_header(points.len()).into_bytes();
    out.reserve(points.len() * 15);
    for p in points {
        for c in p.xyz {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&p.rgb);
    }
    out
}

/// Back-projects every view and writes one PLY atomically; returns the point count.
pub fn write_fused_ply(path: &Path, views: &[CloudView], stride: usize) -> Result<usize> {
    let points: Vec<Point> = views.iter().flat_map(|v| back_project(v, stride)).collect();
    write_atomic(path, &ply_bytes(&points))?;
    Ok(points.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::sample::Camera;
    use crate::data::synth_rig;

    #[test]
    fn a_front_pixel_lands_ahead_of_the_car() {
        // The principal point of CAM_FRONT at 10 m is 10 m ahead of the camera along ego x.
        let (w, h) = (8u32, 6u32);
        let k = synth_rig::intrinsics(Camera::Front, w, h);
        let mut depth = DepthMap::zeros(w as usize, h as usize);
        depth.set(4, 3, 10.0);
        let img = RgbImage::from_pixel(w, h, image::Rgb([1, 2, 3]));
        let view = CloudView {
            depth: &depth,
            image: &img,
            intrinsics: k,
            cam_to_ego: synth_rig::cam_to_ego(Camera::Front),
        };
        let pts = back_project(&view, 1);
        assert_eq!(pts.len(), 1);
        let t = synth_rig::camera_translation(Camera::Front);
        let p = pts[0].xyz;
        assert!(
            (p[0] as f64 - (t.x + 10.0)).abs() < 1e-4
                && (p[1] as f64 - t.y).abs() < 1e-4
                && (p[2] as f64 - t.z).abs() < 1e-4,
            "{p:?}"
        );
        assert_eq!(pts[0].rgb, [1, 2, 3]);
        let bytes = ply_bytes(&pts);
        assert_eq!(bytes.len(), ply_header(1).len() + 15);
    }
}
