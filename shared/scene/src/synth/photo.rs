//! The camera image of a synthetic world: one ray per pixel through the material volume (3D
//! DDA), so the camera sees only the first surface on its way (real occlusion). Shading: the
//! material's base colour, Lambert lighting of the face normal under a fixed sun with a cast
//! shadow, deterministic texture noise per voxel and per 5 cm texel, faint voxel edges on
//! objects, distance haze, a sky gradient, and a little sensor noise.

use crate::render::RgbImage;
use crate::render::raycast::{Coarse, Hit, Volume};

use super::camera::Camera;
use super::materials::{self, MATERIALS};
use super::rng::unit_noise;
use super::world::World;

/// Direction towards the sun (unit), LiDAR frame: high, ahead-left of the car.
const SUN: [f64; 3] = [0.3577, 0.4472, 0.8198];
/// Longest primary ray, metres.
const MAX_RANGE: f64 = 200.0;
const HORIZON: [f64; 3] = [206.0, 216.0, 228.0];
const ZENITH: [f64; 3] = [92.0, 138.0, 204.0];
const FAR_GROUND: [f64; 3] = [112.0, 116.0, 100.0];

/// What one pixel's ray hit: the world voxel index, or `u32::MAX` for sky.
pub type PixelHits = Vec<u32>;

/// Renders the camera image of `world`; `salt` keys the sensor noise (e.g. the frame).
/// Also returns the world voxel each pixel shows.
pub fn photograph(world: &World, camera: &Camera, salt: u64) -> (RgbImage, PixelHits) {
    let (w, h) = (camera.width, camera.height);
    let mut bytes = vec![0u8; w * h * 3];
    let mut hits = vec![u32::MAX; w * h];
    let volume = world.volume();
    let coarse = Coarse::build(&volume, 4, |m| m != 0);
    for r in 0..h {
        for c in 0..w {
            let dir = camera.ray(c as f64, r as f64);
            let hit = coarse.first_solid(&volume, camera.centre, dir, MAX_RANGE, |m| m != 0);
            let colour = match hit {
                Some(hit) => {
                    hits[r * w + c] = hit.index as u32;
                    shade(&volume, &coarse, camera.centre, dir, &hit)
                }
                None => background(dir),
            };
            let o = (r * w + c) * 3;
            for ch in 0..3 {
                let noise = (unit_noise(salt, c as i64, r as i64, ch as i64) - 0.5) * 6.0;
                bytes[o + ch] = (colour[ch] + noise).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    (
        RgbImage {
            width: w as u32,
            height: h as u32,
            pixels: bytes,
        },
        hits,
    )
}

fn background(dir: [f64; 3]) -> [f64; 3] {
    if dir[2] < 0.0 {
        return mix(FAR_GROUND, HORIZON, 0.55);
    }
    let t = (dir[2].asin() / 0.3).clamp(0.0, 1.0);
    mix(HORIZON, ZENITH, t)
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [0, 1, 2].map(|n| a[n] * (1.0 - t) + b[n] * t)
}

fn shade(volume: &Volume, coarse: &Coarse, origin: [f64; 3], dir: [f64; 3], hit: &Hit) -> [f64; 3] {
    let material = hit.value;
    let base = MATERIALS[material as usize].rgb.map(f64::from);
    let mut normal = [0.0; 3];
    normal[hit.face_axis] = hit.face_sign;
    let p = [0, 1, 2].map(|a| origin[a] + dir[a] * hit.t);
    let lit = normal[0] * SUN[0] + normal[1] * SUN[1] + normal[2] * SUN[2];
    let shadowed = lit > 0.0 && in_shadow(volume, coarse, p, normal);
    let diffuse = if shadowed { 0.0 } else { lit.max(0.0) };
    let mut light = 0.48 + 0.62 * diffuse;
    let [i, j, k] = hit.voxel;
    let class = materials::class_of(material);
    let rough = if class == 15 { 0.35 } else { 0.12 };
    light *= 1.0 + rough * (unit_noise(u64::from(material), i as i64, j as i64, k as i64) - 0.5);
    // In-face coordinates of the hit point, for texels and edges.
    let (a, b) = match hit.face_axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let local = |axis: usize| {
        let rel = (p[axis] - super::world::WORLD_ORIGIN[axis]) / super::world::VOXEL;
        rel - rel.floor()
    };
    let (fa, fb) = (local(a), local(b));
    let texel = unit_noise(
        0x7e7,
        (p[a] * 20.0).floor() as i64,
        (p[b] * 20.0).floor() as i64,
        hit.face_axis as i64,
    );
    light *= 1.0 + 0.1 * (texel - 0.5);
    let ground = matches!(class, 9..=12 | 17);
    if !ground && (fa.min(1.0 - fa) < 0.05 || fb.min(1.0 - fb) < 0.05) {
        light *= 0.86;
    }
    let lit_colour = base.map(|c| c * light);
    let haze = 1.0 - (-hit.t / 230.0).exp();
    mix(lit_colour, HORIZON, haze)
}

fn in_shadow(volume: &Volume, coarse: &Coarse, p: [f64; 3], normal: [f64; 3]) -> bool {
    let start = [0, 1, 2].map(|a| p[a] + normal[a] * 0.02 + SUN[a] * 0.02);
    coarse
        .first_solid(volume, start, SUN, 60.0, |m| m != 0)
        .is_some()
}
