//! The synthetic data set: determinism, dense depth against closed forms, sparse LiDAR ground
//! truth against the dense one, neighbouring views seeing the same 3-D points, the CLI, and a
//! timing print for one 6 x 294x532 sample.

use dino_sd::data::nuscenes::Calib;
use dino_sd::data::sample::{Camera, DepthMap};
use dino_sd::data::synth::{frame, SynthConfig, SynthFrame};
use dino_sd::data::synth_rig::{self as rig, PlacedCamera, MAX_DEPTH};
use dino_sd::data::synth_scene::{Road, Scene};
use glam::{DMat4, DVec3};

fn small(seed: u64) -> SynthConfig {
    SynthConfig {
        width: 200,
        height: 112,
        azimuth_step_deg: 0.4,
        ..SynthConfig::new(seed)
    }
}

fn calib(f: &SynthFrame, cam: Camera) -> Calib {
    f.meta
        .camera_calib(cam, f.sample.view(cam).intrinsics)
        .unwrap()
}

#[test]
fn same_seed_same_sample_other_seed_differs() {
    let (a, b, c) = (
        frame(&small(5), 1),
        frame(&small(5), 1),
        frame(&small(6), 1),
    );
    assert_eq!(a.points, b.points);
    assert_eq!(a.meta.sample_token, b.meta.sample_token);
    for (va, vb) in a.sample.views.iter().zip(&b.sample.views) {
        assert_eq!(va.image, vb.image, "{:?} image", va.camera);
        assert_eq!(va.depth, vb.depth);
        assert_eq!(va.dense_depth, vb.dense_depth);
    }
    assert_ne!(
        a.sample.views[0].image, c.sample.views[0].image,
        "another seed gives another street"
    );
    a.sample.validate().unwrap();
}

/// A level camera `h` metres above an empty ground plane: z-depth at row v is h * fy / (v - cy)
/// (similar triangles), sky (0) above the horizon and where that exceeds MAX_DEPTH.
#[test]
fn dense_depth_of_the_ground_plane_is_the_closed_form() {
    let scene = Scene {
        road: Road {
            half_width: 7.0,
            lane_width: 3.5,
        },
        prims: Vec::new(),
    };
    let (w, h) = (160u32, 90u32);
    let mut worst = 0.0f64;
    for cam in Camera::RING {
        let k = rig::intrinsics(cam, w, h);
        let height = 1.5;
        let pose = DMat4::from_translation(DVec3::new(3.0, -1.0, height))
            * DMat4::from_mat3(rig::camera_rotation(cam.yaw_deg().to_radians()));
        let (_, depth) = rig::render_view(&scene, &PlacedCamera::new(pose, k, w, h), 2);
        let (fy, cy) = (k.y_axis.y, k.z_axis.y);
        for v in 0..h as usize {
            let analytic = if v as f64 > cy {
                height * fy / (v as f64 - cy)
            } else {
                f64::INFINITY
            };
            let expect = if analytic <= MAX_DEPTH { analytic } else { 0.0 };
            for u in 0..w as usize {
                let got = depth.get(u, v) as f64;
                let err = (got - expect).abs() / expect.max(1.0);
                worst = worst.max(err);
                assert!(
                    err < 1e-6,
                    "{cam:?} pixel ({u},{v}): got {got}, expected {expect}"
                );
            }
        }
    }
    println!("ground plane: max relative error {worst:.2e} over 6 views");
}

/// In the full street the ego car's clear zone leaves CAM_FRONT's bottom centre rows on the road.
#[test]
fn front_bottom_rows_see_the_road_at_the_analytic_depth() {
    let f = frame(&small(11), 0);
    let view = f.sample.view(Camera::Front);
    let dense = view.dense_depth.as_ref().unwrap();
    let (fy, cy) = (view.intrinsics.y_axis.y, view.intrinsics.z_axis.y);
    let cam_h = rig::camera_translation(Camera::Front).z;
    for v in dense.height - 8..dense.height {
        for u in dense.width / 2 - 10..dense.width / 2 + 10 {
            let expect = cam_h * fy / (v as f64 - cy);
            let got = dense.get(u, v) as f64;
            assert!(
                (got - expect).abs() < 1e-4 * expect,
                "pixel ({u},{v}): {got} vs {expect}"
            );
        }
    }
}

/// Inverse depth is affine in (u, v) on a plane, so a LiDAR point within half a pixel of a pixel
/// centre differs from the dense value by at most half the local 1/z steps (plus 1e-3 relative).
/// Returns None at depth edges (a neighbour is sky or 5% nearer or farther).
fn inverse_depth_bound(dense: &DepthMap, u: usize, v: usize) -> Option<f64> {
    if u == 0 || v == 0 || u + 1 >= dense.width || v + 1 >= dense.height {
        return None;
    }
    let iz = |x: usize, y: usize| {
        let z = dense.get(x, y) as f64;
        (z > 0.0).then(|| 1.0 / z)
    };
    let c = iz(u, v)?;
    let gu = (iz(u + 1, v)? - c).abs().max((c - iz(u - 1, v)?).abs());
    let gv = (iz(u, v + 1)? - c).abs().max((c - iz(u, v - 1)?).abs());
    // A jump of over 5% in 1/z to a neighbour is a depth edge (or a surface too oblique to check).
    (gu.max(gv) <= 0.05 * c).then_some(0.5 * (gu + gv) + 1e-3 * c)
}

#[derive(Default, Debug)]
struct Agreement {
    consistent: usize,
    /// The point is farther than the surface the camera sees: hidden from the camera by parallax
    /// (the LiDAR sits 0.3 to 1.5 m from each camera), or a neighbouring surface.
    behind: usize,
    in_front: usize,
    edge: usize,
    outside: usize,
}

impl Agreement {
    fn add(&mut self, dense: &DepthMap, u: f64, v: f64, z: f64) {
        let (ur, vr) = (u.round_ties_even(), v.round_ties_even());
        if ur < 0.0 || vr < 0.0 || ur >= dense.width as f64 || vr >= dense.height as f64 {
            self.outside += 1;
            return;
        }
        let (x, y) = (ur as usize, vr as usize);
        let Some(bound) = inverse_depth_bound(dense, x, y) else {
            self.edge += 1;
            return;
        };
        let diff = 1.0 / z - 1.0 / dense.get(x, y) as f64;
        match diff {
            d if d.abs() <= bound => self.consistent += 1,
            d if d < 0.0 => self.behind += 1,
            _ => self.in_front += 1,
        }
    }

    fn checked(&self) -> usize {
        self.consistent + self.behind + self.in_front
    }
}

#[test]
fn sparse_lidar_depth_lies_on_the_dense_surfaces() {
    let f = frame(&SynthConfig::new(21), 0);
    let lidar = f.meta.lidar_calib();
    let mut all = Agreement::default();
    for view in &f.sample.views {
        let dense = view.dense_depth.as_ref().unwrap();
        let cam = calib(&f, view.camera);
        let pts = dino_sd::data::nuscenes_gt::lidar_to_camera(&f.points, &lidar, &cam);
        let mut a = Agreement::default();
        for p in pts.iter().filter(|p| p[2] > 0.0) {
            let (u, v) = dino_sd::data::nuscenes_gt::pixel_of(&cam.intrinsics, *p);
            a.add(dense, u, v, p[2] as f64);
        }
        let valid_sparse = view.depth.valid_count();
        println!("{:?}: {a:?}, sparse pixels {valid_sparse}", view.camera);
        assert!(
            a.checked() > 1000,
            "{:?}: too few LiDAR points to check",
            view.camera
        );
        assert!(
            a.in_front * 200 <= a.checked(),
            "{:?}: points in front of the rendered surface: {a:?}",
            view.camera
        );
        all.consistent += a.consistent;
        all.behind += a.behind;
        all.in_front += a.in_front;
        all.edge += a.edge;
    }
    let frac = all.consistent as f64 / all.checked() as f64;
    println!(
        "sparse vs dense: {:.2}% consistent, {:.2}% behind (parallax), {} in front, {} at edges",
        100.0 * frac,
        100.0 * all.behind as f64 / all.checked() as f64,
        all.in_front,
        all.edge
    );
    assert!(
        frac > 0.85,
        "only {:.2}% of LiDAR points lie on the dense surfaces",
        100.0 * frac
    );
}

/// Unprojects pixels of one camera with its dense depth, carries them through global coordinates
/// into the ring neighbour (whose ego pose is another timestamp's) and checks the neighbour's
/// dense depth there.
fn overlap(f: &SynthFrame, a: Camera, b: Camera) -> Agreement {
    let (ca, cb) = (calib(f, a), calib(f, b));
    let b_from_a =
        (cb.ego_to_global * cb.sensor_to_ego).inverse() * ca.ego_to_global * ca.sensor_to_ego;
    let dense_a = f.sample.view(a).dense_depth.as_ref().unwrap();
    let dense_b = f.sample.view(b).dense_depth.as_ref().unwrap();
    let k_inv = ca.intrinsics.inverse();
    let mut agree = Agreement::default();
    for v in (0..dense_a.height).step_by(2) {
        for u in (0..dense_a.width).step_by(2) {
            let z = dense_a.get(u, v) as f64;
            if z <= 0.0 {
                continue;
            }
            let p = b_from_a.transform_point3(k_inv * DVec3::new(u as f64, v as f64, 1.0) * z);
            if p.z > 0.1 {
                let q = cb.intrinsics * p;
                agree.add(dense_b, q.x / q.z, q.y / q.z, p.z);
            }
        }
    }
    agree
}

#[test]
fn neighbouring_views_overlap_and_agree() {
    let f = frame(&small(3), 2);
    for cam in Camera::RING {
        let a = overlap(&f, cam, cam.left());
        let frac = a.consistent as f64 / a.checked().max(1) as f64;
        println!(
            "{:?} -> {:?}: {a:?}, {:.1}% consistent",
            cam,
            cam.left(),
            100.0 * frac
        );
        assert!(
            a.checked() > 100,
            "{cam:?} and {:?} should overlap",
            cam.left()
        );
        // Consistent or hidden behind a nearer surface in the neighbour (parallax between mounts up to
        // 1.7 m apart); a point in front of what the neighbour sees would be a geometry error.
        assert!(frac > 0.4, "{cam:?} -> {:?}: {a:?}", cam.left());
        assert!(
            a.in_front * 100 <= a.checked(),
            "{cam:?} -> {:?}: {a:?}",
            cam.left()
        );
    }
}

#[test]
fn one_full_size_sample_timing() {
    let cfg = SynthConfig::new(1);
    let t = std::time::Instant::now();
    let f = frame(&cfg, 0);
    let secs = t.elapsed().as_secs_f64();
    let sparse: usize = f.sample.views.iter().map(|v| v.depth.valid_count()).sum();
    println!(
        "synth: one 6 x {}x{} sample (render + {} LiDAR points + projection) in {secs:.3} s on {} threads; {sparse} sparse GT pixels",
        cfg.height, cfg.width, f.points.len(), cfg.threads
    );
    assert_eq!(f.sample.views[0].image.dimensions(), (532, 294));
}

#[test]
fn cli_synth_writes_the_layout() {
    let dir = std::env::temp_dir().join(format!("dino-sd-synth-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args([
            "synth",
            "--out",
            dir.to_str().unwrap(),
            "--samples",
            "3",
            "--seed",
            "4",
            "--size",
            "96x64",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for sub in [
        "samples/CAM_BACK",
        "samples/LIDAR_TOP",
        "depth/samples/CAM_FRONT",
        "depth_dense/samples/CAM_FRONT_RIGHT",
    ] {
        assert_eq!(
            std::fs::read_dir(dir.join(sub)).unwrap().count(),
            3,
            "{sub}"
        );
    }
    let train = std::fs::read_to_string(dir.join("datasets/nusc/train.txt")).unwrap();
    let val = std::fs::read_to_string(dir.join("datasets/nusc/val.txt")).unwrap();
    assert_eq!((train.lines().count(), val.lines().count()), (2, 1));
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args(["synth", "--out", dir.to_str().unwrap(), "--size", "96by64"])
        .output()
        .unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("WxH"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn written_calibration_equals_the_rendering_rig() {
    let f = frame(&small(2), 0);
    for cam in Camera::RING {
        let c = calib(&f, cam);
        let diff = (c.sensor_to_ego - rig::cam_to_ego(cam))
            .to_cols_array()
            .iter()
            .fold(0.0f64, |m, x| m.max(x.abs()));
        println!("{cam:?}: max |written - rig| = {diff:.2e}");
        assert!(diff < 1e-12, "{cam:?}: {diff}");
    }
}
