//! Moving road users. Each lane carries vehicles spawned in fixed cells of a lane-space that
//! slides along the street at the lane's speed, so a vehicle keeps its identity and moves
//! smoothly from frame to frame: world x = spawn x + speed * time. Vehicles in the ego's lane
//! move at the ego's speed (a lead vehicle keeps its distance); the overtaking lane is faster;
//! oncoming lanes drive towards the ego. Cyclists ride slowly at the right edge of the road.

use super::layout::{ROAD_TOP, Street};
use super::materials::*;
use super::objects::{self, VehicleSize};
use super::rng::Rng;
use super::world::World;

const CELL: f64 = 22.0;
const CYCLE_CELL: f64 = 40.0;
/// World x range around the ego where road users are painted.
const VIEW: (f64, f64) = (-15.0, 115.0);

/// Paints the road users of frame `frame`, where the ego moves `step` metres per frame and is
/// at world x `ego_x`.
pub fn paint_traffic(w: &mut World, street: &Street, frame: u64, step: f64) {
    let ego_x = frame as f64 * step;
    for lane in 0..street.lanes {
        let forward = lane < street.lanes_forward;
        let speed = if forward {
            1.0 + 0.25 * lane as f64
        } else {
            -1.0 - 0.2 * (lane - street.lanes_forward) as f64
        };
        let travel = speed * step * frame as f64;
        let (lo, hi) = (ego_x + VIEW.0 - travel, ego_x + VIEW.1 - travel);
        for cell in (lo / CELL).floor() as i64..=(hi / CELL).floor() as i64 {
            let mut rng = Rng::keyed(&[street.seed, lane as u64, cell as u64, 0x7aff]);
            if !rng.chance(0.33) {
                continue;
            }
            vehicle(w, street, lane, forward, cell, travel - ego_x, &mut rng);
        }
    }
    let travel = 0.4 * step * frame as f64;
    let (lo, hi) = (ego_x + VIEW.0 - travel, ego_x + VIEW.1 - travel);
    for cell in (lo / CYCLE_CELL).floor() as i64..=(hi / CYCLE_CELL).floor() as i64 {
        let mut rng = Rng::keyed(&[street.seed, cell as u64, 0xc7c1]);
        if rng.chance(0.12) {
            let x = cell as f64 * CYCLE_CELL + rng.range(0.0, CYCLE_CELL - 2.0) + travel - ego_x;
            if !(-2.5..2.5).contains(&x) {
                objects::bicyclist(w, x, street.y_right + 0.55, ROAD_TOP);
            }
        }
    }
}

/// One vehicle of spawn cell `cell` in `lane`; `shift` converts spawn x to LiDAR x.
fn vehicle(
    w: &mut World,
    street: &Street,
    lane: usize,
    forward: bool,
    cell: i64,
    shift: f64,
    rng: &mut Rng,
) {
    let heading = if forward { 1.0 } else { -1.0 };
    let kind = rng.weighted(&[0.9, 0.035, 0.03, 0.035]);
    let size = match kind {
        0 => VehicleSize {
            length: rng.range(3.9, 4.8),
            width: rng.range(1.7, 1.95),
            height: rng.range(1.4, 1.75),
        },
        1 => VehicleSize {
            length: rng.range(7.0, 9.5),
            width: 2.4,
            height: rng.range(3.0, 3.6),
        },
        2 => VehicleSize {
            length: rng.range(10.5, 12.5),
            width: 2.5,
            height: rng.range(2.9, 3.2),
        },
        _ => VehicleSize {
            length: 2.0,
            width: 0.6,
            height: 1.8,
        },
    };
    let x =
        cell as f64 * CELL + rng.range(0.5, CELL - size.length - 0.5) + size.length / 2.0 + shift;
    // The ego's own place in its lane stays free; a lead vehicle keeps at least 12 m.
    if lane == 0 && x - size.length / 2.0 < 12.0 && x + size.length / 2.0 > -6.0 {
        return;
    }
    let y = street.lane_centre(lane) + rng.range(-0.3, 0.3);
    match kind {
        0 => {
            let paint = CAR_PAINT_0 + rng.below(CAR_PAINT_COUNT as usize) as u8;
            objects::car(w, x, y, ROAD_TOP, heading, size, paint);
        }
        1 => objects::truck(w, x, y, ROAD_TOP, heading, size),
        2 => objects::bus(w, x, y, ROAD_TOP, size),
        _ => objects::motorcycle(w, x - 1.0, y, ROAD_TOP, true),
    }
}
