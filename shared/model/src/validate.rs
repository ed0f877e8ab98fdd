//! Cross-field rules of a [`ModelConfig`]; every violation is reported, not just the first.

use crate::config::ModelConfig;

/// Checks every rule; returns all violations as readable sentences naming the field.
pub(crate) fn validate(cfg: &ModelConfig) -> Result<(), Vec<String>> {
    let mut p = Problems::default();
    let g = cfg.grid.size;
    p.check(g.iter().all(|&n| n > 0), || {
        format!("grid.size must be positive, found {g:?}")
    });
    p.check(cfg.grid.classes >= 2 && cfg.grid.classes <= 255, || {
        format!(
            "grid.classes must be in 2..=255, found {}",
            cfg.grid.classes
        )
    });
    for a in 0..3 {
        let (lo, hi) = (cfg.grid.extent_min[a], cfg.grid.extent_max[a]);
        p.check(lo.is_finite() && hi.is_finite() && lo < hi, || {
            format!(
                "grid.extent-min[{a}] = {lo} must be finite and below grid.extent-max[{a}] = {hi}"
            )
        });
    }
    let t = cfg.triplane.size;
    p.check(t.iter().all(|&n| n > 0), || {
        format!("triplane.size must be positive, found {t:?}")
    });
    p.check(cfg.triplane.channels > 0, || {
        "triplane.channels must be positive".into()
    });
    uniform_factor(&mut p, "triplane.size", g, t);

    let e = &cfg.vae.encoder;
    p.check(
        e.dim > 0 && e.heads > 0 && e.dim.is_multiple_of(e.heads),
        || {
            format!(
                "vae.encoder.dim ({}) must be a positive multiple of vae.encoder.heads ({})",
                e.dim, e.heads
            )
        },
    );
    p.check(e.point_freqs > 0 && e.point_freqs <= 32, || {
        format!(
            "vae.encoder.point-freqs must be in 1..=32, found {}",
            e.point_freqs
        )
    });
    p.check(e.plane_freqs > 0 && e.plane_freqs <= 32, || {
        format!(
            "vae.encoder.plane-freqs must be in 1..=32, found {}",
            e.plane_freqs
        )
    });
    p.check(e.ff_mult > 0, || {
        "vae.encoder.ff-mult must be positive".into()
    });

    let d = &cfg.vae.decoder;
    p.check(d.sample_size.iter().all(|&n| n > 0), || {
        format!(
            "vae.decoder.sample-size must be positive, found {:?}",
            d.sample_size
        )
    });
    p.check(!d.mlp.is_empty(), || {
        "vae.decoder.mlp needs at least one layer".into()
    });
    if let Some(f) = uniform_factor(&mut p, "vae.decoder.sample-size", g, d.sample_size) {
        let stages = f.trailing_zeros() as usize;
        p.check(d.ups.len() == stages, || {
            format!(
                "vae.decoder.ups must have log2(grid/sample-size) = {stages} entries, found {}",
                d.ups.len()
            )
        });
    }
    let widths = d.mlp.iter().chain(&d.convs).chain(&d.ups);
    p.check(widths.clone().all(|&n| n > 0), || {
        "vae.decoder widths must be positive".into()
    });

    let c = &cfg.coarse;
    p.check(c.image.iter().all(|&n| n > 0), || {
        format!("coarse.image must be positive, found {:?}", c.image)
    });
    p.check(c.downsample > 0, || {
        "coarse.downsample must be positive".into()
    });
    p.check(
        !c.backbone.is_empty() && c.backbone.iter().all(|&n| n > 0),
        || {
            format!(
                "coarse.backbone needs positive channels, found {:?}",
                c.backbone
            )
        },
    );
    p.check(c.lift_dim > 0 && c.unet.iter().all(|&n| n > 0), || {
        "coarse.lift-dim and coarse.unet must be positive".into()
    });
    p.check(
        c.lift_grid.iter().all(|&n| n > 0 && n.is_multiple_of(2)),
        || {
            format!(
                "coarse.lift-grid must be positive and even, found {:?}",
                c.lift_grid
            )
        },
    );
    uniform_factor(&mut p, "coarse.lift-grid", g, c.lift_grid);

    let m = &cfg.dit;
    p.check(
        m.dim > 0 && m.heads > 0 && m.dim.is_multiple_of(m.heads),
        || {
            format!(
                "dit.dim ({}) must be a positive multiple of dit.heads ({})",
                m.dim, m.heads
            )
        },
    );
    p.check(m.dim.is_multiple_of(4), || {
        format!(
            "dit.dim must be a multiple of 4 (2D sin-cos embedding), found {}",
            m.dim
        )
    });
    p.check(m.depth > 0 && m.mlp_ratio > 0, || {
        "dit.depth and dit.mlp-ratio must be positive".into()
    });
    p.check(m.freq_dim >= 2 && m.freq_dim.is_multiple_of(2), || {
        format!("dit.freq-dim must be even and >= 2, found {}", m.freq_dim)
    });
    let [sh, sw] = [t[0] + t[2], t[1] + t[2]];
    p.check(
        m.patch > 0 && sh.is_multiple_of(m.patch) && sw.is_multiple_of(m.patch),
        || {
            format!(
                "dit.patch ({}) must divide the canvas {sh}x{sw} (H+D x W+D)",
                m.patch
            )
        },
    );

    let s = &cfg.sampler;
    p.check(s.max_log2_steps <= 16, || {
        format!(
            "sampler.max-log2-steps must be <= 16, found {}",
            s.max_log2_steps
        )
    });
    p.check(
        s.default_steps.is_power_of_two() && s.default_steps <= 1 << s.max_log2_steps.min(16),
        || {
            format!(
                "sampler.default-steps must be a power of two <= 2^max-log2-steps, found {}",
                s.default_steps
            )
        },
    );
    p.check(cfg.init.empty_bias.is_finite(), || {
        "init.empty-bias must be finite".into()
    });
    p.finish()
}

/// Checks that `grid / part` is the same power of two on every axis; returns it.
fn uniform_factor(
    p: &mut Problems,
    field: &str,
    grid: [usize; 3],
    part: [usize; 3],
) -> Option<usize> {
    if part.contains(&0) || grid.contains(&0) {
        return None;
    }
    let divides = (0..3).all(|a| grid[a].is_multiple_of(part[a]));
    let f = grid[0] / part[0];
    let ok = divides && f.is_power_of_two() && (0..3).all(|a| grid[a] / part[a] == f);
    p.check(ok, || {
        format!("grid.size {grid:?} / {field} {part:?} must be the same power of two on every axis")
    });
    ok.then_some(f)
}

#[derive(Default)]
struct Problems(Vec<String>);

impl Problems {
    fn check(&mut self, ok: bool, message: impl FnOnce() -> String) {
        if !ok {
            self.0.push(message());
        }
    }

    fn finish(self) -> Result<(), Vec<String>> {
        if self.0.is_empty() {
            Ok(())
        } else {
            Err(self.0)
        }
    }
}
