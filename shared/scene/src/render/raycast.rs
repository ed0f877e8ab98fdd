//! Ray marching through a voxel volume with the 3D DDA of Amanatides and Woo ("A Fast Voxel
//! Traversal Algorithm for Ray Tracing", Eurographics 1987): every voxel a ray passes through is
//! visited once, in order, until the visitor stops or the ray leaves the volume.

/// A read-only voxel volume of one byte per voxel in C order (`(i * ny + j) * nz + k`).
#[derive(Clone, Copy, Debug)]
pub struct Volume<'a> {
    /// Voxel values, C order.
    pub data: &'a [u8],
    /// Voxels along x, y and z.
    pub dims: [usize; 3],
    /// Lower corner of the volume, metres.
    pub origin: [f64; 3],
    /// Edge of a voxel, metres.
    pub voxel: f64,
}

/// Where a ray stopped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Voxel coordinates (i, j, k).
    pub voxel: [usize; 3],
    /// C-order index of the voxel.
    pub index: usize,
    /// The voxel's value.
    pub value: u8,
    /// Ray parameter where the ray entered the voxel (metres when `dir` is a unit vector).
    pub t: f64,
    /// Axis (0 = x, 1 = y, 2 = z) of the face the ray entered through.
    pub face_axis: usize,
    /// Sign of that face's outward normal along its axis (+1 or -1).
    pub face_sign: f64,
}

impl Volume<'_> {
    /// C-order index of voxel (i, j, k).
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.dims[1] + j) * self.dims[2] + k
    }

    /// Marches from `origin` along `dir` up to parameter `t_max`, calling `visit(index, value)`
    /// for every voxel crossed (in order); stops at the first voxel for which `visit` returns
    /// true and reports it. Rays starting outside the volume enter it first.
    pub fn march(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        t_max: f64,
        visit: impl FnMut(usize, u8) -> bool,
    ) -> Option<Hit> {
        self.march_between(origin, dir, 0.0, None, t_max, visit)
    }

    /// [`Volume::march`] over the ray parameters `[t_min, t_max]` only; `enter_axis` names the
    /// face a ray starting inside the volume is considered to enter through (default: the
    /// axis the ray moves along most).
    pub fn march_between(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        t_min: f64,
        enter_axis: Option<usize>,
        t_max: f64,
        mut visit: impl FnMut(usize, u8) -> bool,
    ) -> Option<Hit> {
        let (t_enter, box_axis) = self.entry(origin, dir, t_min, t_max)?;
        let enter_axis = if t_enter > t_min {
            box_axis
        } else {
            enter_axis.unwrap_or(box_axis)
        };
        let mut cell = [0usize; 3];
        let mut step = [0isize; 3];
        // Steps left along each axis before the ray leaves the volume.
        let mut left = [usize::MAX; 3];
        let mut t_next = [f64::INFINITY; 3];
        let mut t_delta = [f64::INFINITY; 3];
        let strides = [
            (self.dims[1] * self.dims[2]) as isize,
            self.dims[2] as isize,
            1,
        ];
        for a in 0..3 {
            let p = origin[a] + dir[a] * t_enter;
            let rel = (p - self.origin[a]) / self.voxel;
            // Entering through the far side of a face lands exactly on the boundary: clamp.
            let c = (rel.floor().max(0.0) as usize).min(self.dims[a] - 1);
            cell[a] = c;
            if dir[a] > 0.0 {
                step[a] = strides[a];
                left[a] = self.dims[a] - 1 - c;
                let boundary = self.origin[a] + (c + 1) as f64 * self.voxel;
                t_next[a] = (boundary - origin[a]) / dir[a];
                t_delta[a] = self.voxel / dir[a];
            } else if dir[a] < 0.0 {
                step[a] = -strides[a];
                left[a] = c;
                let boundary = self.origin[a] + c as f64 * self.voxel;
                t_next[a] = (boundary - origin[a]) / dir[a];
                t_delta[a] = -self.voxel / dir[a];
            }
        }
        let mut index = self.index(cell[0], cell[1], cell[2]);
        let mut t = t_enter;
        let mut face_axis = enter_axis;
        loop {
            let value = self.data[index];
            if visit(index, value) {
                let face_sign = if dir[face_axis] > 0.0 { -1.0 } else { 1.0 };
                let plane = self.dims[1] * self.dims[2];
                return Some(Hit {
                    voxel: [
                        index / plane,
                        (index / self.dims[2]) % self.dims[1],
                        index % self.dims[2],
                    ],
                    index,
                    value,
                    t,
                    face_axis,
                    face_sign,
                });
            }
            let a = if t_next[0] < t_next[1] {
                if t_next[0] < t_next[2] { 0 } else { 2 }
            } else if t_next[1] < t_next[2] {
                1
            } else {
                2
            };
            t = t_next[a];
            if t > t_max || left[a] == 0 {
                return None;
            }
            left[a] -= 1;
            index = index.wrapping_add_signed(step[a]);
            t_next[a] += t_delta[a];
            face_axis = a;
        }
    }

    /// Ray parameter where the ray enters the volume's box (`t_min` when inside then) and the
    /// axis of the entry face; `None` when it misses the box within `[0, t_max]`.
    fn entry(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        t_min: f64,
        t_max: f64,
    ) -> Option<(f64, usize)> {
        let mut t0 = t_min;
        let mut t1 = t_max;
        let mut axis = dominant_axis(dir);
        for a in 0..3 {
            let lo = self.origin[a];
            let hi = lo + self.dims[a] as f64 * self.voxel;
            if dir[a] == 0.0 {
                if origin[a] < lo || origin[a] >= hi {
                    return None;
                }
                continue;
            }
            let (mut near, mut far) = ((lo - origin[a]) / dir[a], (hi - origin[a]) / dir[a]);
            if near > far {
                std::mem::swap(&mut near, &mut far);
            }
            if near > t0 {
                t0 = near;
                axis = a;
            }
            t1 = t1.min(far);
        }
        (t0 < t1 && self.dims.iter().all(|&n| n > 0)).then_some((t0, axis))
    }
}

/// Empty-space skipping: a coarse grid of `factor`^3 blocks, each marked when any of its voxels
/// is solid; rays skip empty blocks and march voxel by voxel only inside marked ones.
#[derive(Clone, Debug)]
pub struct Coarse {
    factor: usize,
    dims: [usize; 3],
    occupied: Vec<u8>,
}

impl Coarse {
    /// Marks the blocks of `volume` that hold a voxel for which `solid` is true.
    pub fn build(volume: &Volume, factor: usize, solid: impl Fn(u8) -> bool) -> Coarse {
        let factor = factor.max(1);
        let dims = volume.dims.map(|n| n.div_ceil(factor));
        let mut occupied = vec![0u8; dims.iter().product()];
        for i in 0..volume.dims[0] {
            for j in 0..volume.dims[1] {
                let base = volume.index(i, j, 0);
                let row = &volume.data[base..base + volume.dims[2]];
                let cb = ((i / factor) * dims[1] + j / factor) * dims[2];
                for (k, &v) in row.iter().enumerate() {
                    if solid(v) {
                        occupied[cb + k / factor] = 1;
                    }
                }
            }
        }
        Coarse {
            factor,
            dims,
            occupied,
        }
    }

    /// The first voxel of `volume` along the ray for which `solid` is true, skipping empty
    /// blocks; the same answer as `volume.march(origin, dir, t_max, |_, v| solid(v))`.
    pub fn first_solid(
        &self,
        volume: &Volume,
        origin: [f64; 3],
        dir: [f64; 3],
        t_max: f64,
        solid: impl Fn(u8) -> bool,
    ) -> Option<Hit> {
        let coarse = Volume {
            data: &self.occupied,
            dims: self.dims,
            origin: volume.origin,
            voxel: volume.voxel * self.factor as f64,
        };
        let mut found = None;
        let mut t_in = 0.0f64;
        let mut axis_in = None;
        coarse.march_between(origin, dir, 0.0, None, t_max, |index, occupied| {
            let (ci, cj, ck) = (
                index / (self.dims[1] * self.dims[2]),
                (index / self.dims[2]) % self.dims[1],
                index % self.dims[2],
            );
            // Parameter where the ray leaves this block.
            let t_out = (0..3)
                .filter(|&a| dir[a] != 0.0)
                .map(|a| {
                    let c = [ci, cj, ck][a] as f64 + if dir[a] > 0.0 { 1.0 } else { 0.0 };
                    (volume.origin[a] + c * coarse.voxel - origin[a]) / dir[a]
                })
                .fold(f64::INFINITY, f64::min);
            if occupied != 0 {
                let eps = 1e-9 * (1.0 + t_in.abs());
                found = volume.march_between(
                    origin,
                    dir,
                    t_in + eps,
                    axis_in,
                    t_out.min(t_max) + eps,
                    |_, v| solid(v),
                );
                if found.is_some() {
                    return true;
                }
            }
            // The next block is entered through the face whose boundary is nearest.
            axis_in = (0..3).filter(|&a| dir[a] != 0.0).min_by(|&a, &b| {
                let ta = ([ci, cj, ck][a] as f64 + if dir[a] > 0.0 { 1.0 } else { 0.0 })
                    * coarse.voxel
                    + volume.origin[a]
                    - origin[a];
                let tb = ([ci, cj, ck][b] as f64 + if dir[b] > 0.0 { 1.0 } else { 0.0 })
                    * coarse.voxel
                    + volume.origin[b]
                    - origin[b];
                (ta / dir[a]).total_cmp(&(tb / dir[b]))
            });
            t_in = t_out;
            false
        });
        found
    }
}

fn dominant_axis(dir: [f64; 3]) -> usize {
    let m = dir.map(f64::abs);
    if m[0] >= m[1] && m[0] >= m[2] {
        0
    } else if m[1] >= m[2] {
        1
    } else {
        2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume(data: &[u8], dims: [usize; 3]) -> Volume<'_> {
        Volume {
            data,
            dims,
            origin: [0.0; 3],
            voxel: 1.0,
        }
    }

    #[test]
    fn visits_every_voxel_along_an_axis_ray_in_order() {
        let data = vec![0u8; 5];
        let v = volume(&data, [5, 1, 1]);
        let mut seen = Vec::new();
        let hit = v.march([-2.0, 0.5, 0.5], [1.0, 0.0, 0.0], 100.0, |i, _| {
            seen.push(i);
            false
        });
        assert_eq!(hit, None);
        assert_eq!(seen, vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn stops_at_the_first_solid_voxel_and_names_its_entry_face() {
        let mut data = vec![0u8; 5 * 5 * 5];
        let v0 = volume(&data, [5, 5, 5]);
        let idx = v0.index(3, 2, 2);
        data[idx] = 7;
        let v = volume(&data, [5, 5, 5]);
        let hit = v
            .march([0.5, 2.5, 2.5], [1.0, 0.0, 0.0], 100.0, |_, val| val != 0)
            .unwrap();
        assert_eq!(hit.voxel, [3, 2, 2]);
        assert_eq!(hit.value, 7);
        assert_eq!(hit.face_axis, 0);
        assert_eq!(hit.face_sign, -1.0);
        assert!((hit.t - 2.5).abs() < 1e-12);
    }

    #[test]
    fn a_ray_missing_the_box_visits_nothing() {
        let data = vec![0u8; 8];
        let v = volume(&data, [2, 2, 2]);
        let mut n = 0;
        v.march([5.0, 5.0, 5.0], [1.0, 0.0, 0.0], 100.0, |_, _| {
            n += 1;
            false
        });
        assert_eq!(n, 0);
    }

    #[test]
    fn a_diagonal_ray_crosses_face_adjacent_voxels_only() {
        let data = vec![0u8; 4 * 4 * 4];
        let v = volume(&data, [4, 4, 4]);
        let mut cells = Vec::new();
        v.march([0.1, 0.3, 0.7], [0.6, 0.5, 0.3], 100.0, |i, _| {
            cells.push(i);
            false
        });
        for pair in cells.windows(2) {
            let a = coords(pair[0]);
            let b = coords(pair[1]);
            let d: usize = (0..3).map(|x| a[x].abs_diff(b[x])).sum();
            assert_eq!(d, 1, "{a:?} -> {b:?}");
        }
    }

    #[test]
    fn empty_space_skipping_finds_the_same_voxel_as_plain_marching() {
        let dims = [37, 29, 13];
        let mut data = vec![0u8; dims.iter().product()];
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        for _ in 0..60 {
            let n = next() % data.len();
            data[n] = 1 + (next() % 5) as u8;
        }
        let v = volume(&data, dims);
        let coarse = Coarse::build(&v, 4, |x| x != 0);
        for n in 0..3000 {
            let o = [next() % 60, next() % 50, next() % 30].map(|c| c as f64 * 0.77 - 8.0);
            let mut d = [0, 1, 2].map(|_| (next() % 2001) as f64 / 1000.0 - 1.0);
            if n % 7 == 0 {
                d[n % 3] = 0.0;
            }
            if d.iter().all(|&c| c == 0.0) {
                continue;
            }
            let plain = v.march(o, d, 500.0, |_, x| x != 0);
            let fast = coarse.first_solid(&v, o, d, 500.0, |x| x != 0);
            assert_eq!(
                plain.map(|h| (h.index, h.face_axis)),
                fast.map(|h| (h.index, h.face_axis)),
                "ray {n}: {o:?} {d:?}"
            );
        }
    }

    fn coords(index: usize) -> [usize; 3] {
        [index / 16, (index / 4) % 4, index % 4]
    }
}
