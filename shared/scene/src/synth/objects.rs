//! Voxel shapes of the things in a street: vehicles, people, bicycles, trees, poles, signs,
//! buildings, fences and hedges. Every shape is axis-aligned (vehicles drive along x), placed by
//! its footprint centre or corner in the current frame's LiDAR coordinates and painted into a
//! [`World`].

use super::materials::*;
use super::rng::{Rng, unit_noise};
use super::world::World;

/// Extent of a road vehicle.
#[derive(Clone, Copy, Debug)]
pub struct VehicleSize {
    /// Along x, metres.
    pub length: f64,
    /// Along y, metres.
    pub width: f64,
    /// Along z, metres.
    pub height: f64,
}

fn boxed(w: &mut World, x: [f64; 2], y: [f64; 2], z: [f64; 2], material: u8) {
    w.fill_box([x[0], y[0], z[0]], [x[1], y[1], z[1]], material);
}

/// A car centred at (cx, cy) standing on `z0`; `heading` +1 faces +x, -1 faces -x. The body
/// rides above the wheels with an empty gap under it; the cabin sits towards the rear.
pub fn car(w: &mut World, cx: f64, cy: f64, z0: f64, heading: f64, size: VehicleSize, paint: u8) {
    let (hl, hw) = (size.length / 2.0, size.width / 2.0);
    let xs = [cx - hl, cx + hl];
    let ys = [cy - hw, cy + hw];
    boxed(w, xs, ys, [z0 + 0.35, z0 + 0.95], paint);
    // Cabin: from 32 % behind the centre to 18 % ahead of it (mirrored when facing -x).
    let (a, b) = (-0.32 * size.length, 0.18 * size.length);
    let cab = if heading > 0.0 {
        [cx + a, cx + b]
    } else {
        [cx - b, cx - a]
    };
    let cab_y = [cy - hw + 0.1, cy + hw - 0.1];
    boxed(
        w,
        cab,
        cab_y,
        [z0 + 0.95, z0 + size.height - 0.2],
        CAR_GLASS,
    );
    boxed(
        w,
        cab,
        cab_y,
        [z0 + size.height - 0.2, z0 + size.height],
        paint,
    );
    wheels(w, cx, cy, z0, size, 0.9, CAR_TIRE);
}

fn wheels(w: &mut World, cx: f64, cy: f64, z0: f64, size: VehicleSize, inset: f64, tire: u8) {
    let (hl, hw) = (size.length / 2.0, size.width / 2.0);
    for ax in [cx - hl + inset, cx + hl - inset] {
        for ys in [[cy - hw, cy - hw + 0.3], [cy + hw - 0.3, cy + hw]] {
            boxed(w, [ax - 0.35, ax + 0.35], ys, [z0, z0 + 0.55], tire);
        }
    }
}

/// A truck: a cab at the front and a tall box behind it.
pub fn truck(w: &mut World, cx: f64, cy: f64, z0: f64, heading: f64, size: VehicleSize) {
    let (hl, hw) = (size.length / 2.0, size.width / 2.0);
    let ys = [cy - hw, cy + hw];
    let front = cx + heading * hl;
    let cab_back = front - heading * 2.2;
    let box_front = cab_back - heading * 0.3;
    let rear = cx - heading * hl;
    let span = |a: f64, b: f64| [a.min(b), a.max(b)];
    boxed(
        w,
        span(front, cab_back),
        ys,
        [z0 + 0.5, z0 + 2.8],
        TRUCK_CAB,
    );
    boxed(
        w,
        span(box_front, rear),
        ys,
        [z0 + 0.8, z0 + size.height],
        TRUCK_BOX,
    );
    wheels(w, cx, cy, z0, size, 1.2, TRUCK_TIRE);
}

/// A bus or van (class other-vehicle): one body with a window band.
pub fn bus(w: &mut World, cx: f64, cy: f64, z0: f64, size: VehicleSize) {
    let (hl, hw) = (size.length / 2.0, size.width / 2.0);
    let xs = [cx - hl, cx + hl];
    boxed(
        w,
        xs,
        [cy - hw, cy + hw],
        [z0 + 0.4, z0 + size.height],
        BUS_BODY,
    );
    let band = [z0 + size.height * 0.5, z0 + size.height * 0.85];
    boxed(
        w,
        [cx - hl + 0.3, cx + hl - 0.3],
        [cy - hw, cy - hw + 0.2],
        band,
        BUS_GLASS,
    );
    boxed(
        w,
        [cx - hl + 0.3, cx + hl - 0.3],
        [cy + hw - 0.2, cy + hw],
        band,
        BUS_GLASS,
    );
    boxed(
        w,
        [cx - hl, cx - hl + 0.2],
        [cy - hw + 0.2, cy + hw - 0.2],
        band,
        BUS_GLASS,
    );
    boxed(
        w,
        [cx + hl - 0.2, cx + hl],
        [cy - hw + 0.2, cy + hw - 0.2],
        band,
        BUS_GLASS,
    );
    wheels(w, cx, cy, z0, size, 1.5, BUS_TIRE);
}

/// A standing or walking person centred at (cx, cy).
pub fn person(w: &mut World, cx: f64, cy: f64, z0: f64) {
    boxed(
        w,
        [cx - 0.15, cx + 0.15],
        [cy - 0.2, cy + 0.2],
        [z0, z0 + 0.85],
        PERSON_LEGS,
    );
    boxed(
        w,
        [cx - 0.15, cx + 0.15],
        [cy - 0.25, cy + 0.25],
        [z0 + 0.85, z0 + 1.5],
        PERSON_TOP,
    );
    boxed(
        w,
        [cx - 0.1, cx + 0.1],
        [cy - 0.1, cy + 0.1],
        [z0 + 1.5, z0 + 1.75],
        PERSON_SKIN,
    );
}

/// A bicycle along x starting at `x` (wheels at both ends, a frame between).
fn bike(w: &mut World, x: f64, cy: f64, z0: f64, material: u8) {
    let ys = [cy - 0.1, cy + 0.1];
    boxed(w, [x, x + 0.6], ys, [z0, z0 + 0.6], material);
    boxed(w, [x + 1.1, x + 1.7], ys, [z0, z0 + 0.6], material);
    boxed(w, [x + 0.3, x + 1.4], ys, [z0 + 0.6, z0 + 0.9], material);
}

/// A parked bicycle (class bicycle).
pub fn bicycle(w: &mut World, x: f64, cy: f64, z0: f64) {
    bike(w, x, cy, z0, BICYCLE_FRAME);
}

/// A person riding a bicycle (rider and bicycle both class bicyclist).
pub fn bicyclist(w: &mut World, x: f64, cy: f64, z0: f64) {
    bike(w, x, cy, z0, CYCLIST_BIKE);
    boxed(
        w,
        [x + 0.5, x + 1.0],
        [cy - 0.2, cy + 0.2],
        [z0 + 0.9, z0 + 1.55],
        CYCLIST_TOP,
    );
    boxed(
        w,
        [x + 0.7, x + 0.9],
        [cy - 0.1, cy + 0.1],
        [z0 + 1.55, z0 + 1.8],
        CYCLIST_SKIN,
    );
}

/// A motorcycle along x starting at `x`; with a rider it is class motorcyclist.
pub fn motorcycle(w: &mut World, x: f64, cy: f64, z0: f64, ridden: bool) {
    let body = if ridden {
        MOTORCYCLIST_BODY
    } else {
        MOTORCYCLE_BODY
    };
    let ys = [cy - 0.3, cy + 0.3];
    boxed(w, [x, x + 2.0], ys, [z0 + 0.3, z0 + 1.0], body);
    boxed(w, [x, x + 0.6], [cy - 0.1, cy + 0.1], [z0, z0 + 0.3], body);
    boxed(
        w,
        [x + 1.4, x + 2.0],
        [cy - 0.1, cy + 0.1],
        [z0, z0 + 0.3],
        body,
    );
    if ridden {
        boxed(
            w,
            [x + 0.7, x + 1.2],
            [cy - 0.25, cy + 0.25],
            [z0 + 1.0, z0 + 1.55],
            body,
        );
        boxed(
            w,
            [x + 0.8, x + 1.1],
            [cy - 0.15, cy + 0.15],
            [z0 + 1.55, z0 + 1.85],
            MOTORCYCLIST_HELMET,
        );
    }
}

/// A tree: a square trunk and a noisy ellipsoid crown.
pub fn tree(w: &mut World, cx: f64, cy: f64, z0: f64, rng: &mut Rng) {
    let half = if rng.chance(0.5) { 0.1 } else { 0.2 };
    let trunk_h = rng.range(1.8, 3.5);
    boxed(
        w,
        [cx - half, cx + half],
        [cy - half, cy + half],
        [z0, z0 + trunk_h + 0.6],
        BARK,
    );
    let r = rng.range(1.2, 3.0);
    let rz = rng.range(1.2, 2.4);
    let leaves = LEAVES_0 + rng.below(2) as u8;
    let salt = rng.next_u64();
    w.fill_blob(
        [cx, cy, z0 + trunk_h + rz * 0.8],
        [r, r * rng.range(0.85, 1.15), rz],
        leaves,
        0.35,
        salt,
    );
}

/// A bush: a low noisy blob on the ground.
pub fn bush(w: &mut World, cx: f64, cy: f64, z0: f64, rng: &mut Rng) {
    let r = rng.range(0.5, 1.3);
    let salt = rng.next_u64();
    w.fill_blob([cx, cy, z0 + r * 0.6], [r, r, r * 0.8], HEDGE, 0.4, salt);
}

/// A hedge along x over `[x0, x1)` between `y0` and `y1`, with a ragged top.
pub fn hedge(w: &mut World, x0: f64, x1: f64, y: [f64; 2], z0: f64, height: f64, salt: u64) {
    let (si, sj) = (World::span(0, x0, x1), World::span(1, y[0], y[1]));
    for i in si {
        for j in sj.clone() {
            let ragged = unit_noise(salt, i as i64 / 2, j as i64 / 2, 0) * 0.4;
            for k in World::span(2, z0, z0 + height - 0.2 + ragged) {
                w.set(i, j, k, HEDGE);
            }
        }
    }
}

/// A fence (or guard rail) along x, one voxel thick, with posts every 2 m.
pub fn fence(w: &mut World, x0: f64, x1: f64, y: f64, z0: f64, height: f64, material: u8) {
    boxed(
        w,
        [x0, x1],
        [y - 0.1, y + 0.1],
        [z0 + 0.2, z0 + height],
        material,
    );
    let mut x = x0;
    while x < x1 {
        boxed(
            w,
            [x, x + 0.2],
            [y - 0.1, y + 0.1],
            [z0, z0 + height + 0.1],
            material,
        );
        x += 2.0;
    }
}

/// A street lamp: a pole and an arm reaching over the road (`towards` = +1 or -1 in y).
pub fn lamp(w: &mut World, cx: f64, cy: f64, z0: f64, height: f64, towards: f64) {
    boxed(
        w,
        [cx - 0.1, cx + 0.1],
        [cy - 0.1, cy + 0.1],
        [z0, z0 + height],
        POLE_METAL,
    );
    let arm = [cy, cy + towards * 1.6];
    boxed(
        w,
        [cx - 0.1, cx + 0.1],
        [arm[0].min(arm[1]), arm[0].max(arm[1])],
        [z0 + height - 0.2, z0 + height],
        POLE_METAL,
    );
}

/// A traffic sign on a pole, its face towards -x (the approaching ego).
pub fn sign(w: &mut World, cx: f64, cy: f64, z0: f64, rng: &mut Rng) {
    let h = rng.range(2.0, 2.6);
    boxed(
        w,
        [cx - 0.1, cx + 0.1],
        [cy - 0.1, cy + 0.1],
        [z0, z0 + h],
        POLE_METAL,
    );
    let half = rng.range(0.3, 0.45);
    let face = if rng.chance(0.5) { SIGN_BLUE } else { SIGN_RED };
    boxed(
        w,
        [cx - 0.3, cx - 0.1],
        [cy - half, cy + half],
        [z0 + h, z0 + h + 2.0 * half],
        face,
    );
    boxed(
        w,
        [cx - 0.1, cx + 0.1],
        [cy - half, cy + half],
        [z0 + h, z0 + h + 2.0 * half],
        SIGN_BACK,
    );
}

/// A building: a solid block with windows on its street facade. `x` and `y` bound the
/// footprint; the facade faces the road at `y[front]` (0 = low y, 1 = high y).
pub fn building(
    w: &mut World,
    x: [f64; 2],
    y: [f64; 2],
    z0: f64,
    height: f64,
    front: usize,
    rng: &mut Rng,
) {
    let facade = FACADE_0 + rng.below(FACADE_COUNT as usize) as u8;
    boxed(w, x, y, [z0, z0 + height], facade);
    let spacing = rng.range(2.2, 3.4);
    let win_w = rng.range(0.8, spacing - 0.8);
    let floor_h = rng.range(2.8, 3.4);
    let shop = rng.chance(0.4);
    let door_at = x[0] + rng.range(1.0, (x[1] - x[0] - 1.5).max(1.1));
    let layer = if front == 0 {
        World::span(1, y[0], y[0] + 0.2)
    } else {
        World::span(1, y[1] - 0.2, y[1])
    };
    for i in World::span(0, x[0] + 0.4, x[1] - 0.4) {
        let lx = World::centre(0, i) - x[0];
        let in_column = lx.rem_euclid(spacing) < win_w;
        let at_door = (World::centre(0, i) - door_at).abs() < 0.6;
        for k in World::span(2, z0, z0 + height - 0.6) {
            let h = World::centre(2, k) - z0;
            let material = if at_door && h < 2.2 {
                DOOR
            } else if h < floor_h {
                if shop && h > 0.5 && h < 2.6 && !at_door {
                    WINDOW
                } else {
                    continue;
                }
            } else if in_column && (h.rem_euclid(floor_h)) > 0.9 && (h.rem_euclid(floor_h)) < 2.3 {
                WINDOW
            } else {
                continue;
            };
            for j in layer.clone() {
                w.set(i, j, k, material);
            }
        }
    }
}
