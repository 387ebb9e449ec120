//! Procedural street scenes for the synthetic data set: a ground plane with road, lane marks and
//! grass, kerbs, buildings, parked and moving cars, poles and trees, built from analytic primitives
//! (the z = 0 plane, yawed boxes, vertical cylinders, spheres) with exact ray intersections, and
//! procedural textures so that the images have structure for photometric losses and matching.
//!
//! Frame: the street frame, metres, x along the road, y to the left, z up, ground at z = 0.
//! Rays are `o + t d` with `d` not necessarily unit length; intersections return that `t`.

use glam::DVec3;

/// Ray parameter below which a hit is ignored (self-intersection guard), metres along a unit ray.
const T_MIN: f64 = 1e-6;

/// What a surface is made of; picks its texture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Material {
    Ground,
    Kerb,
    Building,
    Car,
    Pole,
    Trunk,
    Foliage,
}

#[derive(Clone, Copy, Debug)]
pub enum Shape {
    /// A box of half extents `half` centred at `center`, turned by `yaw` (cos, sin) about z.
    Box {
        center: DVec3,
        half: DVec3,
        cos: f64,
        sin: f64,
    },
    /// A vertical cylinder of radius `r` at (x, y) from z0 to z1 (top cap closed).
    Cylinder {
        x: f64,
        y: f64,
        r: f64,
        z0: f64,
        z1: f64,
    },
    Sphere {
        center: DVec3,
        r: f64,
    },
}

#[derive(Clone, Copy, Debug)]
pub struct Prim {
    pub shape: Shape,
    pub material: Material,
    /// Base albedo, linear 0..1.
    pub color: [f32; 3],
}

/// The first surface a ray meets.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub normal: DVec3,
    pub material: Material,
    pub color: [f32; 3],
}

/// Road geometry needed for ground texturing.
#[derive(Clone, Copy, Debug)]
pub struct Road {
    /// Half width of the carriageway (kerb to kerb), metres.
    pub half_width: f64,
    pub lane_width: f64,
}

pub struct Scene {
    pub road: Road,
    pub prims: Vec<Prim>,
}

impl Shape {
    pub fn intersect(&self, o: DVec3, d: DVec3) -> Option<(f64, DVec3)> {
        match *self {
            Shape::Box {
                center,
                half,
                cos,
                sin,
            } => intersect_box(o - center, d, half, cos, sin),
            Shape::Cylinder { x, y, r, z0, z1 } => intersect_cylinder(o, d, x, y, r, z0, z1),
            Shape::Sphere { center, r } => intersect_sphere(o - center, d, r),
        }
    }

    /// A sphere that contains the shape (for view culling).
    pub fn bounds(&self) -> (DVec3, f64) {
        match *self {
            Shape::Box { center, half, .. } => (center, half.length()),
            Shape::Cylinder { x, y, r, z0, z1 } => {
                let h = 0.5 * (z1 - z0);
                (DVec3::new(x, y, z0 + h), (h * h + r * r).sqrt())
            }
            Shape::Sphere { center, r } => (center, r),
        }
    }
}

fn rot_z(v: DVec3, cos: f64, sin: f64) -> DVec3 {
    DVec3::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y, v.z)
}

/// Slab test in the box's own frame (`o` relative to the centre).
fn intersect_box(o: DVec3, d: DVec3, half: DVec3, cos: f64, sin: f64) -> Option<(f64, DVec3)> {
    let (lo, ld) = (rot_z(o, cos, -sin), rot_z(d, cos, -sin));
    let (mut t_near, mut t_far, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
    for a in 0..3 {
        if ld[a].abs() < 1e-300 {
            if lo[a].abs() > half[a] {
                return None;
            }
            continue;
        }
        let (t0, t1) = ((-half[a] - lo[a]) / ld[a], (half[a] - lo[a]) / ld[a]);
        let (t0, t1) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
        if t0 > t_near {
            t_near = t0;
            axis = a;
        }
        t_far = t_far.min(t1);
    }
    if t_near > t_far || t_near <= T_MIN * ld.length().recip() {
        return None;
    }
    let mut n = DVec3::ZERO;
    n[axis] = -ld[axis].signum();
    Some((t_near, rot_z(n, cos, sin)))
}

fn intersect_cylinder(
    o: DVec3,
    d: DVec3,
    x: f64,
    y: f64,
    r: f64,
    z0: f64,
    z1: f64,
) -> Option<(f64, DVec3)> {
    let (ox, oy) = (o.x - x, o.y - y);
    let a = d.x * d.x + d.y * d.y;
    let mut best: Option<(f64, DVec3)> = None;
    if a > 0.0 {
        let b = ox * d.x + oy * d.y;
        let disc = b * b - a * (ox * ox + oy * oy - r * r);
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o.z + t * d.z;
            if t > T_MIN && z >= z0 && z <= z1 {
                best = Some((t, DVec3::new(ox + t * d.x, oy + t * d.y, 0.0) / r));
            }
        }
    }
    if d.z != 0.0 && o.z > z1 {
        let t = (z1 - o.z) / d.z;
        let (px, py) = (ox + t * d.x, oy + t * d.y);
        if t > T_MIN && px * px + py * py <= r * r && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, DVec3::Z));
        }
    }
    best
}

fn intersect_sphere(o: DVec3, d: DVec3, r: f64) -> Option<(f64, DVec3)> {
    let a = d.length_squared();
    let b = o.dot(d);
    let disc = b * b - a * (o.length_squared() - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    (t > T_MIN).then(|| (t, (o + t * d) / r))
}

impl Scene {
    /// The nearest hit among the ground plane and `candidates` (indices into `prims`).
    pub fn trace(&self, o: DVec3, d: DVec3, candidates: &[u32]) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        if d.z < 0.0 && o.z > 0.0 {
            let t = -o.z / d.z;
            best = Some(Hit {
                t,
                normal: DVec3::Z,
                material: Material::Ground,
                color: [0.0; 3],
            });
        }
        for &i in candidates {
            let p = &self.prims[i as usize];
            if let Some((t, normal)) = p.shape.intersect(o, d) {
                if best.is_none_or(|b| t < b.t) {
                    best = Some(Hit {
                        t,
                        normal,
                        material: p.material,
                        color: p.color,
                    });
                }
            }
        }
        best
    }

    /// Linear RGB albedo of the surface at world point `p`.
    pub fn albedo(&self, hit: &Hit, p: DVec3) -> [f32; 3] {
        match hit.material {
            Material::Ground => self.ground_albedo(p),
            Material::Kerb => shade_noise(
                [0.62, 0.61, 0.58],
                p.x * 2.0,
                p.y * 2.0,
                0.25,
                tiles(p.x, p.y, 1.0),
            ),
            Material::Building => building_albedo(hit.color, p, hit.normal),
            Material::Car => car_albedo(hit.color, p),
            Material::Pole => shade_noise(hit.color, p.z * 3.0, p.x + p.y, 0.1, 1.0),
            Material::Trunk => shade_noise(hit.color, p.z * 6.0, (p.x + p.y) * 6.0, 0.35, 1.0),
            Material::Foliage => {
                shade_noise(hit.color, p.x * 3.0 + p.z, p.y * 3.0 - p.z, 0.45, 1.0)
            }
        }
    }

    fn ground_albedo(&self, p: DVec3) -> [f32; 3] {
        let road = self.road;
        if p.y.abs() > road.half_width {
            return shade_noise([0.22, 0.36, 0.16], p.x * 1.5, p.y * 1.5, 0.4, 1.0);
        }
        if is_lane_mark(p.x, p.y, road) {
            return shade_noise([0.85, 0.85, 0.82], p.x * 4.0, p.y * 4.0, 0.08, 1.0);
        }
        shade_noise([0.20, 0.20, 0.21], p.x * 3.0, p.y * 3.0, 0.35, 1.0)
    }
}

/// Dashed lane dividers every `lane_width` from the centre (3 m marks, 6 m gaps) and solid edge
/// lines 0.3 m inside the kerbs; marks are 0.15 m wide.
pub fn is_lane_mark(x: f64, y: f64, road: Road) -> bool {
    const HALF_MARK: f64 = 0.075;
    if (y.abs() - (road.half_width - 0.3)).abs() < HALF_MARK {
        return true;
    }
    let k = (y / road.lane_width).round();
    let on_divider = (y - k * road.lane_width).abs() < HALF_MARK
        && k.abs() * road.lane_width < road.half_width - 0.5;
    on_divider && x.rem_euclid(9.0) < 3.0
}

fn building_albedo(base: [f32; 3], p: DVec3, n: DVec3) -> [f32; 3] {
    // Along-wall coordinate: x for walls facing +-y, y for walls facing +-x.
    let s = if n.y.abs() > n.x.abs() { p.x } else { p.y };
    let (fs, fz) = ((s / 2.5).rem_euclid(1.0), (p.z / 3.2).rem_euclid(1.0));
    let window = p.z > 1.0 && fs > 0.25 && fs < 0.75 && fz > 0.3 && fz < 0.8;
    let c = if window { [0.12, 0.15, 0.2] } else { base };
    shade_noise(c, s * 2.0, p.z * 2.0, 0.3, 1.0)
}

fn car_albedo(base: [f32; 3], p: DVec3) -> [f32; 3] {
    let c = if p.z > 1.5 { [0.08, 0.1, 0.12] } else { base };
    shade_noise(c, p.x * 2.0 + p.z, p.y * 2.0 + p.z, 0.15, 1.0)
}

/// Square paving joints every `size` metres darken the albedo.
fn tiles(x: f64, y: f64, size: f64) -> f32 {
    let (fx, fy) = ((x / size).rem_euclid(1.0), (y / size).rem_euclid(1.0));
    if fx < 0.04 || fy < 0.04 {
        0.7
    } else {
        1.0
    }
}

/// `base` modulated by fractal value noise of relative amplitude `amp`, times `factor`.
fn shade_noise(base: [f32; 3], x: f64, y: f64, amp: f32, factor: f32) -> [f32; 3] {
    let n = fbm(x, y) * 2.0 - 1.0;
    let k = (1.0 + amp * n) * factor;
    [base[0] * k, base[1] * k, base[2] * k]
}

/// Three octaves of value noise in [0, 1].
pub fn fbm(x: f64, y: f64) -> f32 {
    let (mut sum, mut amp, mut f) = (0.0, 0.5, 1.0);
    for octave in 0..3u32 {
        sum += amp * value_noise(x * f, y * f, octave);
        amp *= 0.5;
        f *= 2.03;
    }
    sum / 0.875
}

fn value_noise(x: f64, y: f64, salt: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i64, yf as i64);
    let (tx, ty) = (smooth((x - xf) as f32), smooth((y - yf) as f32));
    let h = |dx: i64, dy: i64| lattice(ix + dx, iy + dy, salt);
    let top = h(0, 0) + (h(1, 0) - h(0, 0)) * tx;
    let bottom = h(0, 1) + (h(1, 1) - h(0, 1)) * tx;
    top + (bottom - top) * ty
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

fn lattice(x: i64, y: i64, salt: u32) -> f32 {
    let h = splitmix(x as u64 ^ (y as u64).rotate_left(32) ^ ((salt as u64) << 56));
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// A well-mixed hash of one word: one SplitMix64 step from it.
pub fn splitmix(mut z: u64) -> u64 {
    crate::rng::splitmix64(&mut z)
}

/// A small deterministic generator (SplitMix64 stream) for scene layout.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(splitmix(seed))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(crate::rng::SPLITMIX_GAMMA);
        splitmix(self.0)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.range(0.0, 1.0) < p
    }

    pub fn color(&mut self, lo: f32, hi: f32) -> [f32; 3] {
        [0, 1, 2].map(|_| self.range(lo as f64, hi as f64) as f32)
    }
}
