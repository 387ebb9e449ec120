//! Random street layouts for the synthetic data set: a straight road along the street-frame x axis,
//! kerbs, building rows with gaps, cars parked at the kerbs and driving in the lanes, poles and
//! trees on the pavements. The ego car drives in the first lane right of the centre line at
//! x = 0 (right-hand traffic, as in Boston), and a clear zone around it keeps every camera's bottom
//! rows on the road.
//!
//! Sizes are typical urban values in metres (lane 3.5, kerb 0.15 high, car 4.5 x 1.8 x 1.5).

use super::synth_scene::{Material, Prim, Rng, Road, Scene, Shape};
use glam::DVec3;

/// The layout spans x in [-EXTENT, EXTENT]; beyond 80 m nothing is ground truth anyway.
const EXTENT: f64 = 110.0;
/// No car within this many metres (along x) of the ego car in its own lane.
const CLEAR_AHEAD: f64 = 9.0;
const LANE_WIDTH: f64 = 3.5;
const KERB_HEIGHT: f64 = 0.15;
const PARKING_MIN: f64 = 2.3;
const PARKING_MAX: f64 = 2.8;

/// A street and the ego car's lateral position in it.
pub struct Layout {
    pub scene: Scene,
    pub ego_y: f64,
    pub pavement: f64,
}

pub fn street(rng: &mut Rng) -> Layout {
    // Each side: the driving lanes, then a parking strip of PARKING_MIN..PARKING_MAX at the kerb.
    let lanes_per_side = if rng.chance(0.5) { 1.0 } else { 2.0 };
    let road = Road {
        half_width: lanes_per_side * LANE_WIDTH + rng.range(PARKING_MIN, PARKING_MAX),
        lane_width: LANE_WIDTH,
    };
    let pavement = rng.range(2.5, 5.0);
    let mut prims = Vec::new();
    for side in [-1.0, 1.0] {
        kerb(&mut prims, road, pavement, side);
        buildings(&mut prims, rng, road.half_width + pavement, side);
        street_furniture(&mut prims, rng, road.half_width, pavement, side);
        parked_cars(&mut prims, rng, road.half_width, side);
    }
    let ego_y = -0.5 * LANE_WIDTH;
    moving_cars(&mut prims, rng, road, lanes_per_side as i32, ego_y);
    Layout {
        scene: Scene { road, prims },
        ego_y,
        pavement,
    }
}

fn aabb(center: DVec3, half: DVec3, yaw: f64) -> Shape {
    Shape::Box {
        center,
        half,
        cos: yaw.cos(),
        sin: yaw.sin(),
    }
}

fn kerb(prims: &mut Vec<Prim>, road: Road, pavement: f64, side: f64) {
    let y = side * (road.half_width + 0.5 * pavement);
    let shape = aabb(
        DVec3::new(0.0, y, 0.5 * KERB_HEIGHT),
        DVec3::new(EXTENT, 0.5 * pavement, 0.5 * KERB_HEIGHT),
        0.0,
    );
    prims.push(Prim {
        shape,
        material: Material::Kerb,
        color: [0.6; 3],
    });
}

fn buildings(prims: &mut Vec<Prim>, rng: &mut Rng, front: f64, side: f64) {
    let mut x = -EXTENT + rng.range(0.0, 10.0);
    while x < EXTENT {
        let width = rng.range(8.0, 22.0);
        let (depth, height) = (rng.range(8.0, 16.0), rng.range(6.0, 28.0));
        let setback = if rng.chance(0.3) {
            rng.range(1.0, 6.0)
        } else {
            0.0
        };
        let y = side * (front + setback + 0.5 * depth);
        let shape = aabb(
            DVec3::new(x + 0.5 * width, y, 0.5 * height),
            DVec3::new(0.5 * width, 0.5 * depth, 0.5 * height),
            0.0,
        );
        let color = rng.color(0.25, 0.75);
        prims.push(Prim {
            shape,
            material: Material::Building,
            color,
        });
        x += width
            + if rng.chance(0.35) {
                rng.range(3.0, 12.0)
            } else {
                0.0
            };
    }
}

fn street_furniture(
    prims: &mut Vec<Prim>,
    rng: &mut Rng,
    half_width: f64,
    pavement: f64,
    side: f64,
) {
    let mut x = -EXTENT + rng.range(0.0, 15.0);
    while x < EXTENT {
        let pole = Shape::Cylinder {
            x,
            y: side * (half_width + 0.5),
            r: 0.12,
            z0: 0.0,
            z1: rng.range(5.0, 8.0),
        };
        prims.push(Prim {
            shape: pole,
            material: Material::Pole,
            color: [0.45, 0.45, 0.48],
        });
        x += rng.range(14.0, 26.0);
    }
    let mut x = -EXTENT + rng.range(0.0, 10.0);
    while x < EXTENT {
        let (y, trunk_h) = (side * (half_width + pavement - 1.0), rng.range(2.2, 3.5));
        let trunk = Shape::Cylinder {
            x,
            y,
            r: rng.range(0.15, 0.3),
            z0: 0.0,
            z1: trunk_h,
        };
        prims.push(Prim {
            shape: trunk,
            material: Material::Trunk,
            color: [0.32, 0.22, 0.13],
        });
        let r = rng.range(1.3, 2.4);
        let crown = Shape::Sphere {
            center: DVec3::new(x, y, trunk_h + 0.7 * r),
            r,
        };
        prims.push(Prim {
            shape: crown,
            material: Material::Foliage,
            color: rng.color(0.12, 0.4),
        });
        x += rng.range(9.0, 20.0);
    }
}

/// A car as two boxes: body and cabin, `x`, `y` the body centre on the ground.
fn car(prims: &mut Vec<Prim>, rng: &mut Rng, x: f64, y: f64, yaw: f64) {
    let color = rng.color(0.05, 0.85);
    let (len, width) = (rng.range(1.9, 2.5), rng.range(0.85, 1.0));
    let body = aabb(DVec3::new(x, y, 0.75), DVec3::new(len, width, 0.5), yaw);
    prims.push(Prim {
        shape: body,
        material: Material::Car,
        color,
    });
    let cabin = aabb(
        DVec3::new(x - 0.2 * yaw.cos(), y - 0.2 * yaw.sin(), 1.55),
        DVec3::new(0.55 * len, 0.9 * width, 0.3),
        yaw,
    );
    prims.push(Prim {
        shape: cabin,
        material: Material::Car,
        color,
    });
}

fn parked_cars(prims: &mut Vec<Prim>, rng: &mut Rng, half_width: f64, side: f64) {
    let mut x = -EXTENT + rng.range(0.0, 8.0);
    while x < EXTENT {
        if rng.chance(0.6) {
            let yaw = rng.range(-0.05, 0.05)
                + if side > 0.0 {
                    std::f64::consts::PI
                } else {
                    0.0
                };
            car(prims, rng, x, side * (half_width - 0.5 * PARKING_MIN), yaw);
        }
        x += rng.range(6.0, 11.0);
    }
}

/// Cars in every lane, driving with (right of centre) or against (left) the ego car.
fn moving_cars(prims: &mut Vec<Prim>, rng: &mut Rng, road: Road, lanes: i32, ego_y: f64) {
    for lane in 0..lanes {
        for side in [-1.0, 1.0] {
            let y = side * (lane as f64 + 0.5) * road.lane_width;
            let mut x = -EXTENT + rng.range(0.0, 20.0);
            while x < EXTENT {
                let near_ego = (y - ego_y).abs() < 1.0 && x.abs() < CLEAR_AHEAD;
                if !near_ego && rng.chance(0.5) {
                    let yaw = rng.range(-0.03, 0.03)
                        + if side > 0.0 {
                            std::f64::consts::PI
                        } else {
                            0.0
                        };
                    let (cx, cy) = (x + rng.range(-1.0, 1.0), y + rng.range(-0.3, 0.3));
                    car(prims, rng, cx, cy, yaw);
                }
                x += rng.range(12.0, 30.0);
            }
        }
    }
}
