//! A surround sample: six camera views in the SurroundDepth ring order, each with its RGB image,
//! pinhole intrinsics, camera-to-ego extrinsics and depth ground truth.
//!
//! Glossary: V views (6), H x W pixels. Depth maps are row-major (H, W) float32 z-depth in metres,
//! 0 = no ground truth at that pixel.
//!
//! Frames (nuScenes conventions): ego x forward, y left, z up; camera x right, y down, z forward.

use crate::error::{Error, Result};
use glam::{DMat3, DMat4};

/// The six nuScenes cameras. The declaration order is the ring order of SurroundDepth
/// (`datasets/nusc_dataset.py` `camera_names`, SurroundDepth): going round the car
/// counter-clockwise seen from above, so the index grows with the camera's yaw.
/// An RGB image as interleaved (H, W, 3) floats in [0, 1].
pub(crate) fn rgb_f32(img: &image::RgbImage) -> Vec<f32> {
    img.as_raw().iter().map(|&b| b as f32 / 255.0).collect()
}

/// Interleaved (H, W, 3) views -> planar (V, 3, H, W), the model's input layout, appended to `out`.
pub(crate) fn to_planar(views: &[Vec<f32>], h: usize, w: usize, out: &mut Vec<f32>) {
    out.reserve(views.len() * 3 * h * w);
    for v in views {
        for c in 0..3 {
            out.extend((0..h * w).map(|i| v[i * 3 + c]));
        }
    }
}

/// Views of a surround sample: the cameras of the ring.
pub const VIEWS: usize = Camera::RING.len();

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Camera {
    Front,
    FrontLeft,
    BackLeft,
    Back,
    BackRight,
    FrontRight,
}

impl Camera {
    /// All six in ring order.
    pub const RING: [Camera; 6] = [
        Camera::Front,
        Camera::FrontLeft,
        Camera::BackLeft,
        Camera::Back,
        Camera::BackRight,
        Camera::FrontRight,
    ];

    /// The nuScenes channel name (`sensor.json` `channel`, the folder under `samples/`).
    pub fn name(self) -> &'static str {
        match self {
            Camera::Front => "CAM_FRONT",
            Camera::FrontLeft => "CAM_FRONT_LEFT",
            Camera::BackLeft => "CAM_BACK_LEFT",
            Camera::Back => "CAM_BACK",
            Camera::BackRight => "CAM_BACK_RIGHT",
            Camera::FrontRight => "CAM_FRONT_RIGHT",
        }
    }

    /// SurroundDepth's short id (`camera_ids` in `datasets/nusc_dataset.py`).
    pub fn id(self) -> &'static str {
        match self {
            Camera::Front => "front",
            Camera::FrontLeft => "front_left",
            Camera::BackLeft => "back_left",
            Camera::Back => "back",
            Camera::BackRight => "back_right",
            Camera::FrontRight => "front_right",
        }
    }

    /// Nominal yaw about the ego z axis in degrees, 0 = forward, positive = to the left
    /// (the nuScenes rig: front 0, front-left 55, back-left 110, back 180, back-right -110,
    /// front-right -55; calibrated values in v1.0 are within a degree or two of these).
    pub fn yaw_deg(self) -> f64 {
        match self {
            Camera::Front => 0.0,
            Camera::FrontLeft => 55.0,
            Camera::BackLeft => 110.0,
            Camera::Back => 180.0,
            Camera::BackRight => -110.0,
            Camera::FrontRight => -55.0,
        }
    }

    pub fn index(self) -> usize {
        Camera::RING.iter().position(|&c| c == self).unwrap()
    }

    pub fn from_index(i: usize) -> Camera {
        Camera::RING[i % 6]
    }

    pub fn from_name(name: &str) -> Option<Camera> {
        Camera::RING
            .into_iter()
            .find(|c| c.name() == name || c.id() == name)
    }

    /// The ring neighbour with the larger yaw (to the left): front -> front_left -> ... -> front.
    pub fn left(self) -> Camera {
        Camera::from_index(self.index() + 1)
    }

    /// The ring neighbour with the smaller yaw (to the right).
    pub fn right(self) -> Camera {
        Camera::from_index(self.index() + 5)
    }
}

/// A float32 (H, W) depth map, 0 = invalid.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl DepthMap {
    pub fn zeros(width: usize, height: usize) -> Self {
        DepthMap {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Self {
        assert_eq!(
            data.len(),
            width * height,
            "depth map data of {} values for {height}x{width}",
            data.len()
        );
        DepthMap {
            width,
            height,
            data,
        }
    }

    pub fn get(&self, u: usize, v: usize) -> f32 {
        self.data[v * self.width + u]
    }

    pub fn set(&mut self, u: usize, v: usize, z: f32) {
        self.data[v * self.width + u] = z;
    }

    /// Number of pixels with ground truth.
    pub fn valid_count(&self) -> usize {
        self.data.iter().filter(|&&z| z > 0.0).count()
    }
}

/// One camera of a surround sample.
#[derive(Clone, Debug)]
pub struct View {
    pub camera: Camera,
    pub image: image::RgbImage,
    /// Pinhole K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels of `image`.
    pub intrinsics: DMat3,
    /// Camera-to-ego rigid transform (nuScenes `calibrated_sensor` rotation and translation).
    pub cam_to_ego: DMat4,
    /// Sparse ground truth (LiDAR projected), possibly at another resolution than `image`.
    pub depth: DepthMap,
    /// Dense ground truth where the source has it (the synthetic renderer does).
    pub dense_depth: Option<DepthMap>,
}

/// Six views of one instant, in [`Camera::RING`] order.
#[derive(Clone, Debug)]
pub struct SurroundSample {
    /// The nuScenes sample token (or another unique name).
    pub token: String,
    pub views: Vec<View>,
}

impl SurroundSample {
    /// Checks six views in ring order sharing one image size. The errors list every view and size.
    pub fn validate(&self) -> Result<()> {
        let named: Vec<(String, &image::RgbImage)> = self
            .views
            .iter()
            .map(|v| (v.camera.name().to_string(), &v.image))
            .collect();
        let in_ring_order = self.views.iter().map(|v| v.camera).eq(Camera::RING);
        check_views(&self.token, &named, in_ring_order).map(|_| ())
    }

    /// "CAM_FRONT 532x294, CAM_FRONT_LEFT 532x294, ..." (width x height).
    pub fn listing(&self) -> String {
        let named: Vec<(String, &image::RgbImage)> = self
            .views
            .iter()
            .map(|v| (v.camera.name().to_string(), &v.image))
            .collect();
        listing(&named)
    }

    pub fn view(&self, camera: Camera) -> &View {
        self.views
            .iter()
            .find(|v| v.camera == camera)
            .expect("validated sample has every camera")
    }
}

/// "CAM_FRONT 100x61, CAM_FRONT_LEFT 100x61, ..." (width x height) for named images.
pub fn listing(views: &[(String, &image::RgbImage)]) -> String {
    views
        .iter()
        .map(|(n, v)| format!("{n} {}x{}", v.width(), v.height()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The one check of a surround input: [`VIEWS`] images (in ring order, as the caller knows)
/// sharing one size, which it returns (width, height); the errors list every view and its size.
pub fn check_views(
    token: &str,
    views: &[(String, &image::RgbImage)],
    in_ring_order: bool,
) -> Result<(u32, u32)> {
    if views.len() != VIEWS || !in_ring_order {
        return Err(Error::ViewCount {
            token: token.to_string(),
            count: views.len(),
            listing: listing(views),
        });
    }
    let first = views[0].1.dimensions();
    if views.iter().any(|(_, v)| v.dimensions() != first) {
        return Err(Error::MixedSizes {
            token: token.to_string(),
            listing: listing(views),
        });
    }
    Ok(first)
}
