//! The synthetic sensor rig: six pinhole cameras and a roof LiDAR in the nuScenes layout, the ego
//! motion between sensor timestamps, and the ray casting that renders a view (colour and exact
//! z-depth per pixel) and a LiDAR sweep.
//!
//! Frames: street (scene), global (nuScenes `ego_pose`), ego, camera and lidar (nuScenes
//! `calibrated_sensor`). Pixel (u, v) is the ray through image coordinates (u, v) with the
//! nuScenes/OpenCV convention that integer coordinates are pixel centres, so a point projecting to
//! (u, v) lands in pixel (round(u), round(v)) as SurroundDepth's exporter rounds it.

use super::sample::{Camera, DepthMap};
use super::synth_scene::{Hit, Scene};
use glam::{DMat3, DMat4, DQuat, DVec3};

/// Depth beyond which a pixel is sky: the protocol's max depth (SurroundDepth, 0.1 to 80 m).
pub const MAX_DEPTH: f64 = 80.0;
/// Horizontal fields of view of the nuScenes cameras (nuScenes sensor spec: 70 degrees, CAM_BACK 110).
pub const HFOV_DEG: f64 = 70.0;
pub const HFOV_BACK_DEG: f64 = 110.0;
/// LiDAR: Velodyne HDL-32E as on nuScenes LIDAR_TOP: 32 beams from -30.67 to +10.67 degrees.
pub const LIDAR_BEAMS: usize = 32;
pub const LIDAR_ELEV_MIN_DEG: f64 = -30.67;
pub const LIDAR_ELEV_MAX_DEG: f64 = 10.67;
/// Maximum LiDAR range kept, metres (the protocol's max depth).
pub const LIDAR_RANGE: f64 = 80.0;
/// LIDAR_TOP spins at 20 Hz in nuScenes: one sweep takes 50 ms.
pub const SWEEP_US: f64 = 50_000.0;

/// Camera mount positions on the ego car in metres (ego frame), from nuScenes v1.0 calibration
/// (scene-0061, rounded): x forward, y left, z up.
pub fn camera_translation(cam: Camera) -> DVec3 {
    match cam {
        Camera::Front => DVec3::new(1.70, 0.02, 1.51),
        Camera::FrontLeft => DVec3::new(1.52, 0.49, 1.51),
        Camera::BackLeft => DVec3::new(1.04, 0.81, 1.56),
        Camera::Back => DVec3::new(0.03, 0.00, 1.57),
        Camera::BackRight => DVec3::new(1.05, -0.48, 1.56),
        Camera::FrontRight => DVec3::new(1.58, -0.49, 1.51),
    }
}

/// LIDAR_TOP mount: translation and yaw (nuScenes: about (0.94, 0, 1.84), turned -90 degrees so
/// that the lidar x axis points to the right of the car).
pub const LIDAR_TRANSLATION: [f64; 3] = [0.94, 0.0, 1.84];
pub const LIDAR_YAW_DEG: f64 = -90.0;

/// Camera-to-ego rotation for a level camera turned by `yaw` (radians, left positive):
/// camera x (right), y (down), z (forward) in ego coordinates, as columns.
pub fn camera_rotation(yaw: f64) -> DMat3 {
    let (s, c) = yaw.sin_cos();
    DMat3::from_cols(
        DVec3::new(s, -c, 0.0),
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::new(c, s, 0.0),
    )
}

pub fn cam_to_ego(cam: Camera) -> DMat4 {
    let q = DQuat::from_mat3(&camera_rotation(cam.yaw_deg().to_radians()));
    DMat4::from_rotation_translation(q, camera_translation(cam))
}

pub fn lidar_to_ego() -> DMat4 {
    let q = DQuat::from_rotation_z(LIDAR_YAW_DEG.to_radians());
    DMat4::from_rotation_translation(q, DVec3::from_array(LIDAR_TRANSLATION))
}

/// Pinhole intrinsics for a `width` x `height` image: square pixels, principal point at the centre,
/// focal length from the camera's horizontal field of view.
pub fn intrinsics(cam: Camera, width: u32, height: u32) -> DMat3 {
    let hfov = if cam == Camera::Back {
        HFOV_BACK_DEG
    } else {
        HFOV_DEG
    };
    let f = 0.5 * width as f64 / (0.5 * hfov.to_radians()).tan();
    let (cx, cy) = (0.5 * width as f64, 0.5 * height as f64);
    DMat3::from_cols(
        DVec3::new(f, 0.0, 0.0),
        DVec3::new(0.0, f, 0.0),
        DVec3::new(cx, cy, 1.0),
    )
}

/// Camera trigger time relative to the LiDAR keyframe, microseconds: nuScenes fires each camera as
/// the spinning LiDAR sweeps across the camera's centre, so the offset follows the yaw.
pub fn camera_offset_us(cam: Camera) -> i64 {
    (-cam.yaw_deg() / 360.0 * SWEEP_US).round() as i64
}

/// The ego car's motion: constant speed and yaw rate, pose given at the LiDAR time.
#[derive(Clone, Copy, Debug)]
pub struct EgoMotion {
    /// Street-frame pose at the LiDAR timestamp.
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub speed: f64,
    pub yaw_rate: f64,
}

impl EgoMotion {
    /// Ego-to-street transform `dt_us` microseconds after the LiDAR timestamp.
    pub fn street_from_ego(&self, dt_us: i64) -> DMat4 {
        let dt = dt_us as f64 * 1e-6;
        let yaw = self.yaw + self.yaw_rate * dt;
        let mid = self.yaw + 0.5 * self.yaw_rate * dt;
        let p = DVec3::new(
            self.x + self.speed * dt * mid.cos(),
            self.y + self.speed * dt * mid.sin(),
            0.0,
        );
        DMat4::from_rotation_translation(DQuat::from_rotation_z(yaw), p)
    }
}

/// A camera placed in the street frame, ready to cast pixel rays.
pub struct PlacedCamera {
    pub origin: DVec3,
    /// Street-from-camera rotation.
    pub rot: DMat3,
    pub k: DMat3,
    pub width: u32,
    pub height: u32,
}

impl PlacedCamera {
    pub fn new(street_from_cam: DMat4, k: DMat3, width: u32, height: u32) -> Self {
        let rot = DMat3::from_mat4(street_from_cam);
        PlacedCamera {
            origin: street_from_cam.w_axis.truncate(),
            rot,
            k,
            width,
            height,
        }
    }

    /// Street-frame direction of pixel (u, v), scaled so that its camera-frame z is 1: the ray
    /// parameter of a hit is then its z-depth.
    pub fn ray(&self, u: f64, v: f64) -> DVec3 {
        let (fx, fy, cx, cy) = (
            self.k.x_axis.x,
            self.k.y_axis.y,
            self.k.z_axis.x,
            self.k.z_axis.y,
        );
        self.rot * DVec3::new((u - cx) / fx, (v - cy) / fy, 1.0)
    }

    /// Indices of primitives whose bounding sphere can meet the view frustum.
    pub fn visible(&self, scene: &Scene) -> Vec<u32> {
        let (w, h) = (self.width as f64, self.height as f64);
        let corners = [(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)].map(|(u, v)| self.ray(u, v));
        let forward = self.rot.z_axis;
        let planes: Vec<DVec3> = (0..4)
            .map(|i| corners[i].cross(corners[(i + 1) % 4]).normalize())
            .collect();
        let inward = |n: DVec3| if n.dot(forward) < 0.0 { -n } else { n };
        let planes: Vec<DVec3> = planes.into_iter().map(inward).collect();
        let keep = |c: DVec3, r: f64| {
            let p = c - self.origin;
            p.dot(forward) > -r
                && p.dot(forward) < MAX_DEPTH + r
                && planes.iter().all(|n| p.dot(*n) > -r)
        };
        (0..scene.prims.len() as u32)
            .filter(|&i| {
                let (c, r) = scene.prims[i as usize].shape.bounds();
                keep(c, r)
            })
            .collect()
    }
}

/// Sun direction (towards the sun) and light levels for Lambertian shading.
const SUN: DVec3 = DVec3::new(0.36, 0.48, 0.8);
const AMBIENT: f32 = 0.35;

/// Renders rows `rows` of a view: RGB (3 bytes a pixel) and z-depth (0 = sky beyond [`MAX_DEPTH`]).
pub fn render_rows(
    scene: &Scene,
    cam: &PlacedCamera,
    cand: &[u32],
    rows: std::ops::Range<u32>,
    rgb: &mut [u8],
    depth: &mut [f32],
) {
    let w = cam.width as usize;
    for (r, v) in rows.enumerate() {
        for u in 0..w {
            let d = cam.ray(u as f64, v as f64);
            let hit = scene
                .trace(cam.origin, d, cand)
                .filter(|h| h.t <= MAX_DEPTH);
            let (color, z) = match hit {
                Some(h) => (shade(scene, &h, cam.origin + h.t * d), h.t as f32),
                None => (sky(d), 0.0),
            };
            let i = r * w + u;
            depth[i] = z;
            rgb[3 * i..3 * i + 3].copy_from_slice(&to_srgb8(color));
        }
    }
}

fn shade(scene: &Scene, hit: &Hit, p: DVec3) -> [f32; 3] {
    let a = scene.albedo(hit, p);
    let lambert = hit.normal.dot(SUN.normalize()).max(0.0) as f32;
    let k = AMBIENT + (1.0 - AMBIENT) * lambert;
    a.map(|c| c * k)
}

fn sky(d: DVec3) -> [f32; 3] {
    let up = (d.z / d.length()).clamp(0.0, 1.0) as f32;
    [0.55 - 0.25 * up, 0.7 - 0.2 * up, 0.95 - 0.05 * up]
}

fn to_srgb8(c: [f32; 3]) -> [u8; 3] {
    c.map(|x| (x.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0 + 0.5) as u8)
}

/// Renders a whole view on `threads` threads (rows interleaved in blocks).
pub fn render_view(
    scene: &Scene,
    cam: &PlacedCamera,
    threads: usize,
) -> (image::RgbImage, DepthMap) {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let cand = cam.visible(scene);
    let mut rgb = vec![0u8; 3 * w * h];
    let mut depth = vec![0f32; w * h];
    let rows_per = h.div_ceil(threads.max(1)).max(1);
    std::thread::scope(|s| {
        for (i, (c, d)) in rgb
            .chunks_mut(3 * w * rows_per)
            .zip(depth.chunks_mut(w * rows_per))
            .enumerate()
        {
            let v0 = (i * rows_per) as u32;
            let rows = v0..v0 + (d.len() / w) as u32;
            let cand = &cand;
            s.spawn(move || render_rows(scene, cam, cand, rows, c, d));
        }
    });
    let img = image::RgbImage::from_raw(w as u32, h as u32, rgb).expect("buffer of w*h*3 bytes");
    (img, DepthMap::from_vec(w, h, depth))
}

/// Beam elevations in radians, lowest first (the ring index is the position).
pub fn beam_elevations() -> Vec<f64> {
    let step = (LIDAR_ELEV_MAX_DEG - LIDAR_ELEV_MIN_DEG) / (LIDAR_BEAMS - 1) as f64;
    (0..LIDAR_BEAMS)
        .map(|i| (LIDAR_ELEV_MIN_DEG + step * i as f64).to_radians())
        .collect()
}

/// One sweep from `street_from_lidar`: points in the lidar frame as nuScenes stores them,
/// (x, y, z, intensity 0..255, ring), rounded to float32, in azimuth order. Misses and hits beyond
/// [`LIDAR_RANGE`] give no point. Azimuth blocks are cast on `threads` threads.
pub fn lidar_sweep(
    scene: &Scene,
    street_from_lidar: DMat4,
    azimuth_step_deg: f64,
    threads: usize,
) -> Vec<[f32; 5]> {
    let n_az = (360.0 / azimuth_step_deg).round() as usize;
    let per = n_az.div_ceil(threads.max(1));
    let blocks: Vec<Vec<[f32; 5]>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..n_az)
            .step_by(per)
            .map(|a0| {
                s.spawn(move || {
                    sweep_block(
                        scene,
                        street_from_lidar,
                        azimuth_step_deg,
                        a0..(a0 + per).min(n_az),
                    )
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("lidar thread"))
            .collect()
    });
    blocks.concat()
}

fn sweep_block(
    scene: &Scene,
    street_from_lidar: DMat4,
    step_deg: f64,
    azimuths: std::ops::Range<usize>,
) -> Vec<[f32; 5]> {
    let rot = DMat3::from_mat4(street_from_lidar);
    let origin = street_from_lidar.w_axis.truncate();
    // Only primitives within range can return a point.
    let in_range = |i: &u32| {
        let (c, r) = scene.prims[*i as usize].shape.bounds();
        (c - origin).length() < LIDAR_RANGE + r
    };
    let cand: Vec<u32> = (0..scene.prims.len() as u32).filter(in_range).collect();
    let elevations = beam_elevations();
    let mut points = Vec::with_capacity(azimuths.len() * LIDAR_BEAMS);
    for a in azimuths {
        let az = (a as f64 * step_deg).to_radians();
        for (ring, &el) in elevations.iter().enumerate() {
            let dir = DVec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let Some(hit) = scene
                .trace(origin, rot * dir, &cand)
                .filter(|h| h.t <= LIDAR_RANGE)
            else {
                continue;
            };
            let p = dir * hit.t;
            let albedo = scene.albedo(&hit, origin + rot * p);
            let intensity = (albedo.iter().sum::<f32>() / 3.0 * 255.0)
                .clamp(0.0, 255.0)
                .round();
            points.push([p.x as f32, p.y as f32, p.z as f32, intensity, ring as f32]);
        }
    }
    points
}
