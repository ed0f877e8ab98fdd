//! The street a sequence drives along: a straight road along world x with lanes, kerbs,
//! sidewalks and parking strips, cut into 40 m blocks whose sides each belong to a zone (urban
//! rows of buildings, suburban gardens, parks, rural fields and woods), with occasional cross
//! streets. Everything is a pure function of (seed, sequence, block), so every frame of a drive
//! sees the same street.

use super::materials::*;
use super::rng::{Rng, hash, unit_noise};
use super::world::World;

/// Length of a block along the street, metres.
pub const BLOCK_LEN: f64 = 40.0;
/// Blocks sharing one zone per side.
const DISTRICT_BLOCKS: i64 = 3;
/// Top of the road surface (top face of voxel layer k = 1), LiDAR z, metres.
pub const ROAD_TOP: f64 = -1.6;
/// Top of sidewalks (one voxel above the road).
pub const SIDEWALK_TOP: f64 = -1.4;

/// What lines one side of a block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Zone {
    /// Closed rows of multi-storey buildings.
    Urban,
    /// Detached houses behind gardens, fences and hedges.
    Suburban,
    /// Lawns and many trees.
    Park,
    /// Fields and woods, usually no sidewalk.
    Rural,
}

/// The cross-section of one side of a block, distances outward from the road edge.
#[derive(Clone, Copy, Debug)]
pub struct Side {
    /// The zone.
    pub zone: Zone,
    /// Width of the parking strip (0 when none).
    pub parking: f64,
    /// Width of the sidewalk, kerb included (0 when none).
    pub sidewalk: f64,
    /// Seed of this side's objects.
    pub seed: u64,
}

impl Side {
    /// Distance from the road edge where the plot (buildings, gardens, fields) begins.
    pub fn plot_start(&self) -> f64 {
        self.parking + self.sidewalk
    }
}

/// One 40 m block of the street.
#[derive(Clone, Copy, Debug)]
pub struct Block {
    /// Block number along the street.
    pub index: i64,
    /// World x where the block starts.
    pub x0: f64,
    /// Width of the cross street at the start of the block (0 when none).
    pub cross: f64,
    /// Right side (y below the road) and left side.
    pub sides: [Side; 2],
}

impl Block {
    /// World x where objects of the sides may start (after the cross street and its sidewalk).
    pub fn plot_x0(&self, side: usize) -> f64 {
        if self.cross > 0.0 {
            self.x0 + self.cross + self.sides[side].sidewalk.max(1.5)
        } else {
            self.x0
        }
    }

    /// World x where sidewalk and parking objects may start.
    pub fn strip_x0(&self) -> f64 {
        self.x0 + self.cross
    }

    /// World x where the block ends.
    pub fn x1(&self) -> f64 {
        self.x0 + BLOCK_LEN
    }
}

/// The street of one sequence.
#[derive(Clone, Debug)]
pub struct Street {
    /// Seed of the sequence (seed and sequence number hashed).
    pub seed: u64,
    /// Number of lanes.
    pub lanes: usize,
    /// Lane width, metres.
    pub lane_width: f64,
    /// y of the road's right edge (the ego drives in the rightmost lane, centred near y = 0).
    pub y_right: f64,
    /// Lanes driving in +x (the ego's direction); the others drive towards the ego.
    pub lanes_forward: usize,
    /// Probability that a district is urban.
    pub urbanness: f64,
}

impl Street {
    /// The street of (seed, sequence).
    pub fn new(seed: u64, sequence: u32) -> Self {
        let key = hash(&[seed, u64::from(sequence), 0x5747]);
        let mut rng = Rng::keyed(&[key]);
        let lanes = [2, 3, 4][rng.weighted(&[0.55, 0.15, 0.3])];
        let lane_width = rng.range(3.1, 3.6);
        let y_right = -lane_width / 2.0 + rng.range(-0.25, 0.25);
        let lanes_forward = if lanes == 4 { 2 } else { lanes - 1 };
        let urbanness = rng.range(0.15, 0.6);
        Street {
            seed: key,
            lanes,
            lane_width,
            y_right,
            lanes_forward,
            urbanness,
        }
    }

    /// y of the road's left edge.
    pub fn y_left(&self) -> f64 {
        self.y_right + self.lanes as f64 * self.lane_width
    }

    /// y of the centre of lane `n` (0 = the ego's, rightmost).
    pub fn lane_centre(&self, n: usize) -> f64 {
        self.y_right + (n as f64 + 0.5) * self.lane_width
    }

    /// The block containing world x.
    pub fn block_at(&self, x_world: f64) -> Block {
        self.block((x_world / BLOCK_LEN).floor() as i64)
    }

    /// Block number `index`.
    pub fn block(&self, index: i64) -> Block {
        let mut rng = Rng::keyed(&[self.seed, index as u64, 0xb10c]);
        let cross = if rng.chance(0.2) {
            rng.range(9.0, 14.0)
        } else {
            0.0
        };
        let sides = [0, 1].map(|s| self.side(index, s));
        let rural_both = sides.iter().all(|s| s.zone == Zone::Rural);
        Block {
            index,
            x0: index as f64 * BLOCK_LEN,
            cross: if rural_both { 0.0 } else { cross },
            sides,
        }
    }

    fn side(&self, block: i64, side: usize) -> Side {
        let district = block.div_euclid(DISTRICT_BLOCKS);
        let mut zr = Rng::keyed(&[self.seed, district as u64, side as u64, 0xd157]);
        let u = self.urbanness;
        let zone = [Zone::Urban, Zone::Suburban, Zone::Park, Zone::Rural]
            [zr.weighted(&[u, (1.0 - u) * 0.5, (1.0 - u) * 0.2, (1.0 - u) * 0.3])];
        let mut rng = Rng::keyed(&[self.seed, block as u64, side as u64, 0x51de]);
        let (p_parking, sidewalk) = match zone {
            Zone::Urban => (0.6, rng.range(2.4, 4.4)),
            Zone::Suburban => (0.4, rng.range(1.8, 3.0)),
            Zone::Park => (0.2, rng.range(2.0, 3.2)),
            Zone::Rural => (0.0, if rng.chance(0.3) { 1.6 } else { 0.0 }),
        };
        let parking = if rng.chance(p_parking) {
            rng.range(2.2, 2.6)
        } else {
            0.0
        };
        Side {
            zone,
            parking,
            sidewalk,
            seed: rng.next_u64(),
        }
    }

    /// Paints the ground (road, markings, parking, kerbs, sidewalks and the plots' ground) of
    /// every world column; `ego_x` is the world x of the current LiDAR origin.
    pub fn paint_ground(&self, world: &mut World, ego_x: f64) {
        let nx = super::world::WORLD_DIMS[0];
        let ny = super::world::WORLD_DIMS[1];
        for i in 0..nx {
            let xw = World::centre(0, i) + ego_x;
            let block = self.block_at(xw);
            for j in 0..ny {
                let y = World::centre(1, j);
                let (material, top) = self.ground_at(&block, xw, y);
                for k in 1..=top {
                    world.set(i, j, k, material);
                }
            }
        }
    }

    /// Ground material and top voxel layer at world (x, y).
    fn ground_at(&self, block: &Block, xw: f64, y: f64) -> (u8, usize) {
        let in_cross = xw < block.x0 + block.cross;
        let (yr, yl) = (self.y_right, self.y_left());
        if (yr..yl).contains(&y) {
            return (self.road_material(xw, y, in_cross), 1);
        }
        if in_cross {
            return (ASPHALT, 1);
        }
        let (side, d) = if y < yr { (0, yr - y) } else { (1, y - yl) };
        let s = &block.sides[side];
        if d < s.parking {
            let bay = (xw - block.x0).rem_euclid(5.8) < 0.2;
            return (if bay { PARKING_MARK } else { PARKING_ASPHALT }, 1);
        }
        if d < s.plot_start() {
            let kerb = d < s.parking + 0.2;
            return (if kerb { CURB } else { PAVING }, 2);
        }
        // The sidewalk turns along the cross street.
        if block.cross > 0.0 && xw < block.x0 + block.cross + s.sidewalk.max(1.5) {
            return (PAVING, 2);
        }
        self.plot_ground(s, xw, y)
    }

    fn road_material(&self, xw: f64, y: f64, in_cross: bool) -> u8 {
        if in_cross {
            return ASPHALT;
        }
        let on_line = |line: f64| (y - line).abs() <= 0.1;
        let edge = on_line(self.y_right + 0.3) || on_line(self.y_left() - 0.3);
        let mut marked = edge;
        for n in 1..self.lanes {
            let line = self.y_right + n as f64 * self.lane_width;
            if on_line(line) {
                let dashed = n != self.lanes_forward;
                marked |= !dashed || xw.rem_euclid(12.0) < 4.0;
            }
        }
        if marked { LANE_MARK } else { ASPHALT }
    }

    fn plot_ground(&self, side: &Side, xw: f64, y: f64) -> (u8, usize) {
        // Smooth-ish patches: noise on a 2 m lattice.
        let cell = |scale: f64, salt: u64| {
            unit_noise(
                side.seed ^ salt,
                (xw / scale).floor() as i64,
                (y / scale).floor() as i64,
                0,
            )
        };
        match side.zone {
            Zone::Urban => (OTHER_GROUND_MAT, 1),
            Zone::Suburban | Zone::Park => {
                let bump = usize::from(cell(1.4, 3) < 0.15);
                (GRASS, 1 + bump)
            }
            Zone::Rural => {
                let material = if cell(3.0, 1) < 0.3 { DIRT } else { GRASS };
                let bump = usize::from(cell(1.2, 2) < 0.25);
                (material, 1 + bump)
            }
        }
    }
}
