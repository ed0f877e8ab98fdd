//! What stands along each side of a block: parked vehicles, lamps, signs, street trees and
//! pedestrians on the sidewalk, and the zone's plot (building rows, houses behind gardens,
//! parks, fields and woods).

use super::layout::{Block, ROAD_TOP, SIDEWALK_TOP, Side, Street, Zone};
use super::materials::*;
use super::objects::{self, VehicleSize};
use super::rng::Rng;
use super::world::World;

/// Paints everything that stands on both sides of `block`; `ego_x` is the current LiDAR
/// origin's world x.
pub fn paint_block(w: &mut World, street: &Street, block: &Block, ego_x: f64) {
    for side in 0..2 {
        let geo = SideGeometry {
            street,
            block,
            side,
            ego_x,
        };
        let mut rng = Rng::keyed(&[block.sides[side].seed, 1]);
        parking(w, &geo, &mut rng);
        sidewalk(w, &geo, &mut rng);
        plot(w, &geo, &mut rng);
    }
}

/// Converts (world x, distance from the road edge) of one side into LiDAR coordinates.
struct SideGeometry<'a> {
    street: &'a Street,
    block: &'a Block,
    side: usize,
    ego_x: f64,
}

impl SideGeometry<'_> {
    fn s(&self) -> &Side {
        &self.block.sides[self.side]
    }
    fn x(&self, xw: f64) -> f64 {
        xw - self.ego_x
    }
    /// y at distance `d` outward from the road edge.
    fn y(&self, d: f64) -> f64 {
        if self.side == 0 {
            self.street.y_right - d
        } else {
            self.street.y_left() + d
        }
    }
    /// y interval of the band `[d0, d1)` outward from the road edge.
    fn band(&self, d0: f64, d1: f64) -> [f64; 2] {
        let (a, b) = (self.y(d0), self.y(d1));
        [a.min(b), a.max(b)]
    }
    /// +1 or -1: the y direction pointing at the road.
    fn towards_road(&self) -> f64 {
        if self.side == 0 { 1.0 } else { -1.0 }
    }
    /// Vehicles park facing the traffic of their side.
    fn heading(&self) -> f64 {
        if self.side == 0 { 1.0 } else { -1.0 }
    }
    /// Index of the footprint edge that faces the road (0 = low y).
    fn front(&self) -> usize {
        if self.side == 0 { 1 } else { 0 }
    }
}

fn car_size(rng: &mut Rng) -> VehicleSize {
    let suv = rng.chance(0.2);
    VehicleSize {
        length: rng.range(3.9, 4.8),
        width: rng.range(1.7, 1.95),
        height: if suv {
            rng.range(1.6, 1.8)
        } else {
            rng.range(1.4, 1.6)
        },
    }
}

fn parking(w: &mut World, g: &SideGeometry, rng: &mut Rng) {
    let s = *g.s();
    if s.parking <= 0.0 {
        return;
    }
    let cy = g.y(s.parking / 2.0);
    let mut x = g.block.strip_x0() + rng.range(0.3, 2.0);
    while x + 5.0 < g.block.x1() {
        if !rng.chance(0.7) {
            x += 5.8;
            continue;
        }
        let kind = rng.weighted(&[0.93, 0.025, 0.02, 0.025]);
        let len = match kind {
            0 => {
                let size = car_size(rng);
                let paint = CAR_PAINT_0 + rng.below(CAR_PAINT_COUNT as usize) as u8;
                objects::car(
                    w,
                    g.x(x + size.length / 2.0),
                    cy,
                    ROAD_TOP,
                    g.heading(),
                    size,
                    paint,
                );
                size.length
            }
            1 => {
                let size = VehicleSize {
                    length: rng.range(4.8, 5.6),
                    width: 1.95,
                    height: rng.range(2.0, 2.4),
                };
                objects::bus(w, g.x(x + size.length / 2.0), cy, ROAD_TOP, size);
                size.length
            }
            2 => {
                let size = VehicleSize {
                    length: rng.range(6.5, 8.0),
                    width: 2.3,
                    height: rng.range(2.9, 3.4),
                };
                if x + size.length > g.block.x1() {
                    break;
                }
                objects::truck(
                    w,
                    g.x(x + size.length / 2.0),
                    cy,
                    ROAD_TOP,
                    g.heading(),
                    size,
                );
                size.length
            }
            _ => {
                objects::motorcycle(w, g.x(x), cy, ROAD_TOP, false);
                2.0
            }
        };
        x += len + rng.range(0.8, 2.0);
    }
}

fn sidewalk(w: &mut World, g: &SideGeometry, rng: &mut Rng) {
    let s = *g.s();
    let (x0, x1) = (g.block.strip_x0(), g.block.x1());
    if s.sidewalk <= 0.0 {
        if rng.chance(0.35) {
            objects::fence(w, g.x(x0), g.x(x1), g.y(0.5), ROAD_TOP, 0.8, FENCE_METAL);
        }
        if rng.chance(0.25) {
            objects::sign(w, g.x(rng.range(x0, x1)), g.y(0.9), ROAD_TOP, rng);
        }
        if rng.chance(0.4) {
            let h = rng.range(6.0, 8.0);
            objects::lamp(
                w,
                g.x(x0 + rng.range(2.0, 20.0)),
                g.y(1.2),
                ROAD_TOP,
                h,
                g.towards_road(),
            );
        }
        return;
    }
    let kerb = s.parking + 0.45;
    let mut lamp_x = Vec::new();
    for base in [8.0, 33.0] {
        let x = g.block.x0 + base;
        if x > x0 && x < x1 {
            objects::lamp(
                w,
                g.x(x),
                g.y(kerb),
                SIDEWALK_TOP,
                rng.range(6.0, 7.5),
                g.towards_road(),
            );
            lamp_x.push(x);
        }
    }
    if rng.chance(0.45) {
        let x = rng.range(x0 + 0.5, x1 - 0.5);
        objects::sign(w, g.x(x), g.y(kerb), SIDEWALK_TOP, rng);
    }
    let p_trees = match s.zone {
        Zone::Urban => 0.5,
        Zone::Park => 0.8,
        Zone::Suburban => 0.5,
        Zone::Rural => 0.0,
    };
    if s.sidewalk >= 2.4 && rng.chance(p_trees) {
        let mut x = x0 + rng.range(1.5, 5.0);
        while x < x1 - 1.0 {
            if lamp_x.iter().all(|&l| (l - x).abs() > 1.5) {
                objects::tree(w, g.x(x), g.y(s.plot_start() - 0.8), SIDEWALK_TOP, rng);
            }
            x += rng.range(7.0, 11.0);
        }
    }
    let people = rng.weighted(&[0.35, 0.3, 0.2, 0.15]) + usize::from(s.zone == Zone::Urban);
    for _ in 0..people {
        let x = rng.range(x0 + 0.5, x1 - 0.5);
        let d = rng.range(s.parking + 0.6, (s.plot_start() - 0.4).max(s.parking + 0.7));
        objects::person(w, g.x(x), g.y(d), SIDEWALK_TOP);
    }
    if s.zone == Zone::Urban && rng.chance(0.2) {
        let mut x = rng.range(x0 + 1.0, (x1 - 6.0).max(x0 + 1.1));
        for _ in 0..1 + rng.below(3) {
            objects::bicycle(w, g.x(x), g.y(s.plot_start() - 0.5), SIDEWALK_TOP);
            x += 2.0;
        }
    }
}

fn plot(w: &mut World, g: &SideGeometry, rng: &mut Rng) {
    let s = *g.s();
    let d0 = s.plot_start();
    let (x0, x1) = (g.block.plot_x0(g.side), g.block.x1());
    if x1 - x0 < 4.0 {
        return;
    }
    match s.zone {
        Zone::Urban => {
            let mut x = x0;
            while x < x1 - 3.0 {
                let len = rng.range(8.0, 25.0).min(x1 - x);
                let depth = rng.range(8.0, 14.0);
                let height = rng.range(7.0, 16.0);
                objects::building(
                    w,
                    [g.x(x), g.x(x + len)],
                    g.band(d0, d0 + depth),
                    ROAD_TOP - 0.2,
                    height,
                    g.front(),
                    rng,
                );
                x += len
                    + if rng.chance(0.3) {
                        rng.range(1.0, 3.0)
                    } else {
                        0.0
                    };
            }
        }
        Zone::Suburban => {
            let garden = rng.range(3.0, 8.0);
            let drive = rng.range(x0 + 2.0, x1 - 5.0);
            let boundary = rng.weighted(&[0.35, 0.55, 0.1]);
            for (a, b) in [(x0, drive), (drive + 3.0, x1)] {
                if b - a < 0.5 {
                    continue;
                }
                match boundary {
                    0 => objects::fence(
                        w,
                        g.x(a),
                        g.x(b),
                        g.y(d0 + 0.15),
                        ROAD_TOP,
                        rng.range(1.0, 1.6),
                        FENCE_WOOD,
                    ),
                    1 => objects::hedge(
                        w,
                        g.x(a),
                        g.x(b),
                        g.band(d0 + 0.1, d0 + 0.9),
                        ROAD_TOP,
                        rng.range(1.2, 2.0),
                        rng.next_u64(),
                    ),
                    _ => {}
                }
            }
            let mut x = x0 + rng.range(1.0, 3.0);
            while x + 8.0 < x1 {
                let len = rng.range(9.0, 14.0).min(x1 - x);
                let depth = rng.range(8.0, 12.0);
                let start = d0 + garden;
                objects::building(
                    w,
                    [g.x(x), g.x(x + len)],
                    g.band(start, start + depth),
                    ROAD_TOP - 0.2,
                    rng.range(5.0, 8.5),
                    g.front(),
                    rng,
                );
                for _ in 0..1 + rng.below(2) {
                    let tx = rng.range(x, x + len);
                    objects::tree(
                        w,
                        g.x(tx),
                        g.y(d0 + rng.range(1.5, garden.max(1.6))),
                        ROAD_TOP,
                        rng,
                    );
                }
                for _ in 0..1 + rng.below(5) {
                    objects::bush(
                        w,
                        g.x(rng.range(x, x + len)),
                        g.y(d0 + rng.range(1.0, garden.max(1.1))),
                        ROAD_TOP,
                        rng,
                    );
                }
                let gap = rng.range(4.0, 9.0);
                objects::tree(
                    w,
                    g.x(x + len + gap / 2.0),
                    g.y(start + rng.range(0.0, depth)),
                    ROAD_TOP,
                    rng,
                );
                x += len + gap;
            }
        }
        Zone::Park => {
            if rng.chance(0.3) {
                objects::fence(
                    w,
                    g.x(x0),
                    g.x(x1),
                    g.y(d0 + 0.15),
                    ROAD_TOP,
                    1.2,
                    FENCE_METAL,
                );
            }
            let mut x = x0 + rng.range(1.0, 4.0);
            while x < x1 - 1.0 {
                for _ in 0..1 + rng.below(3) {
                    objects::tree(
                        w,
                        g.x(x + rng.range(-1.0, 1.0)),
                        g.y(d0 + rng.range(2.0, 22.0)),
                        ROAD_TOP,
                        rng,
                    );
                }
                if rng.chance(0.6) {
                    objects::bush(w, g.x(x), g.y(d0 + rng.range(1.0, 10.0)), ROAD_TOP, rng);
                }
                x += rng.range(4.0, 8.0);
            }
        }
        Zone::Rural => rural(w, g, rng, d0, x0, x1),
    }
}

fn rural(w: &mut World, g: &SideGeometry, rng: &mut Rng, d0: f64, x0: f64, x1: f64) {
    let verge = rng.range(2.0, 8.0);
    if rng.chance(0.6) {
        // Woods: overlapping crowns over an undergrowth, some trunks.
        let mut x = x0;
        while x < x1 {
            let mut d = d0 + verge;
            while d < d0 + verge + 16.0 {
                if rng.chance(0.3) {
                    objects::tree(
                        w,
                        g.x(x + rng.range(-0.8, 0.8)),
                        g.y(d + rng.range(0.0, 1.5)),
                        ROAD_TOP,
                        rng,
                    );
                } else {
                    let r = rng.range(1.6, 3.2);
                    let salt = rng.next_u64();
                    let leaves = LEAVES_0 + rng.below(2) as u8;
                    let cz = ROAD_TOP + rng.range(0.8, 4.5);
                    w.fill_blob(
                        [g.x(x), g.y(d + r * 0.5), cz],
                        [r, r, r * 0.9],
                        leaves,
                        0.4,
                        salt,
                    );
                }
                d += rng.range(2.5, 4.0);
            }
            x += rng.range(2.0, 3.5);
        }
    } else {
        if rng.chance(0.4) {
            objects::fence(
                w,
                g.x(x0),
                g.x(x1),
                g.y(d0 + verge),
                ROAD_TOP,
                1.2,
                FENCE_WOOD,
            );
        }
        for _ in 0..rng.below(4) {
            objects::tree(
                w,
                g.x(rng.range(x0, x1)),
                g.y(d0 + verge + rng.range(1.0, 20.0)),
                ROAD_TOP,
                rng,
            );
        }
        for _ in 0..rng.below(5) {
            objects::bush(
                w,
                g.x(rng.range(x0, x1)),
                g.y(d0 + rng.range(0.5, verge + 10.0)),
                ROAD_TOP,
                rng,
            );
        }
    }
}
