//! The built-in coarse predictor (spec section 4): 2D ResNet-style backbone, lateral 1x1 convs,
//! FLoSP lifting into a 3D grid, a two-level 3D encoder-decoder, and a transposed-conv label head
//! with the argmax fused.

mod head;
mod lift;
mod preprocess;

use flowssc_kernels::Isa;
use flowssc_kernels::conv::{Activation, ConvSpec, ConvWorkspace, Residual, ResidualAt};

pub use lift::{Projected, project, project_into};
pub use preprocess::{IMAGENET_MEAN, IMAGENET_STD, adapt_projection, normalise_image};

use crate::ModelConfig;
use crate::nn::{Conv, ConvTranspose, ForwardError, Loader, grow};
use head::LabelHead;

/// One backbone level: an optional stride-2 conv, then residual blocks `(conv1, conv2)`.
struct Level {
    down: Option<Conv>,
    blocks: Vec<(Conv, Conv)>,
    channels: usize,
}

/// The coarse predictor with packed weights and grow-once scratch.
pub struct CoarsePredictor {
    cfg: ModelConfig,
    stem: Conv,
    levels: Vec<Level>,
    lateral: Vec<Conv>,
    enc0: Conv,
    down: Conv,
    enc1: Conv,
    up: ConvTranspose,
    dec0: Conv,
    head: LabelHead,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    image: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
    laterals: Vec<Vec<f32>>,
    lifted: Vec<f32>,
    e0: Vec<f32>,
    projected: Projected,
    level_dims: Vec<[usize; 3]>,
    conv: ConvWorkspace,
}

fn conv3x3(cin: usize, cout: usize, stride: usize) -> ConvSpec {
    ConvSpec::conv2d(cin, cout, [3, 3], [stride, stride], [1, 1])
}

fn conv3d(cin: usize, cout: usize, stride: usize) -> ConvSpec {
    ConvSpec::conv3d(cin, cout, [3, 3, 3], [stride; 3], [1, 1, 1])
}

impl CoarsePredictor {
    /// Builds the predictor from `coarse.*`.
    pub fn new(cfg: &ModelConfig, weights: &Loader<'_>) -> Result<Self, ForwardError> {
        let c = &cfg.coarse;
        let relu = Activation::Relu;
        let stem = weights.conv("coarse.backbone.stem", conv3x3(3, c.backbone[0], 2), relu)?;
        let mut levels = Vec::new();
        for (l, &ch) in c.backbone.iter().enumerate() {
            let p = format!("coarse.backbone.levels.{l}");
            let down = if l > 0 {
                Some(weights.conv(
                    &format!("{p}.down"),
                    conv3x3(c.backbone[l - 1], ch, 2),
                    relu,
                )?)
            } else {
                None
            };
            let blocks = (0..c.blocks)
                .map(|b| {
                    Ok((
                        weights.conv(&format!("{p}.blocks.{b}.conv1"), conv3x3(ch, ch, 1), relu)?,
                        weights.conv(&format!("{p}.blocks.{b}.conv2"), conv3x3(ch, ch, 1), relu)?,
                    ))
                })
                .collect::<Result<Vec<_>, ForwardError>>()?;
            levels.push(Level {
                down,
                blocks,
                channels: ch,
            });
        }
        let lateral = c
            .backbone
            .iter()
            .enumerate()
            .map(|(l, &ch)| {
                let spec = ConvSpec::conv2d(ch, c.lift_dim, [1, 1], [1, 1], [0, 0]);
                weights.conv(&format!("coarse.lateral.{l}"), spec, Activation::None)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let [u0, u1] = c.unet;
        Ok(CoarsePredictor {
            cfg: cfg.clone(),
            stem,
            levels,
            lateral,
            enc0: weights.conv("coarse.unet.enc0", conv3d(c.lift_dim, u0, 1), relu)?,
            down: weights.conv("coarse.unet.down", conv3d(u0, u1, 2), relu)?,
            enc1: weights.conv("coarse.unet.enc1", conv3d(u1, u1, 1), relu)?,
            up: weights.conv_transpose("coarse.unet.up", 2, relu)?,
            dec0: weights.conv("coarse.unet.dec0", conv3d(u0, u0, 1), relu)?,
            head: LabelHead::new(weights, "coarse.head", cfg.coarse_factor())?,
            scratch: Scratch::default(),
        })
    }

    /// Predicts class labels (`[Gx][Gy][Gz]`) from a u8 RGB frame (`[height][width][3]`) with
    /// its calibration (`p2` of the original image, `tr` velodyne -> camera).
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &mut self,
        isa: Isa,
        rgb: &[u8],
        width: usize,
        height: usize,
        p2: &[[f64; 4]; 3],
        tr: &[[f64; 4]; 3],
        labels: &mut [u8],
    ) -> Result<(), ForwardError> {
        let bytes = width.checked_mul(height).and_then(|n| n.checked_mul(3));
        if bytes != Some(rgb.len()) {
            return Err(ForwardError::Input {
                what: "image",
                expected: format!("{width}x{height}x3 bytes"),
                found: format!("{} bytes", rgb.len()),
            });
        }
        let [hi, wi] = self.cfg.coarse.image;
        let f = self.cfg.coarse.downsample;
        let mut image = std::mem::take(&mut self.scratch.image);
        let normalised = grow(&mut image, hi * wi * 3);
        normalise_image(rgb, width, height, hi, wi, f, normalised);
        let p = adapt_projection(p2, f);
        let result = self.forward_normalised(isa, normalised, &p, tr, labels);
        self.scratch.image = image;
        result
    }

    /// [`CoarsePredictor::forward`] on an already normalised network image (`[Hi][Wi][3]`
    /// f32) with its adapted projection `p`.
    pub fn forward_normalised(
        &mut self,
        isa: Isa,
        image: &[f32],
        p: &[[f64; 4]; 3],
        tr: &[[f64; 4]; 3],
        labels: &mut [u8],
    ) -> Result<(), ForwardError> {
        let c = &self.cfg.coarse;
        let [hi, wi] = c.image;
        if image.len() != hi * wi * 3 {
            return Err(ForwardError::Input {
                what: "network image",
                expected: format!("{hi}x{wi}x3 values"),
                found: image.len().to_string(),
            });
        }
        if labels.len() != self.cfg.num_voxels() {
            return Err(ForwardError::Input {
                what: "coarse labels",
                expected: format!("{} voxels", self.cfg.num_voxels()),
                found: labels.len().to_string(),
            });
        }
        let s = &mut self.scratch;
        // Backbone: stem, then per level (down, residual blocks); keep each level's lateral.
        let mut dims = self.stem.output_dims([1, hi, wi]);
        let x = grow(&mut s.a, dims[1] * dims[2] * self.stem.out_channels());
        self.stem
            .forward(isa, image, [1, hi, wi], None, x, &mut s.conv)?;
        s.laterals.resize_with(self.levels.len(), Vec::new);
        let level_dims = &mut s.level_dims;
        level_dims.clear();
        for (l, level) in self.levels.iter().enumerate() {
            if let Some(down) = &level.down {
                let out_dims = down.output_dims(dims);
                let n_in = dims[1] * dims[2] * self.levels[l - 1].channels;
                let out = grow(&mut s.b, out_dims[1] * out_dims[2] * level.channels);
                down.forward(isa, &s.a[..n_in], dims, None, out, &mut s.conv)?;
                std::mem::swap(&mut s.a, &mut s.b);
                dims = out_dims;
            }
            let n = dims[1] * dims[2] * level.channels;
            for (conv1, conv2) in &level.blocks {
                let h = grow(&mut s.b, n);
                conv1.forward(isa, &s.a[..n], dims, None, h, &mut s.conv)?;
                let out = grow(&mut s.c, n);
                let skip = Residual {
                    data: &s.a[..n],
                    at: ResidualAt::BeforeActivation,
                };
                conv2.forward(isa, &s.b[..n], dims, Some(skip), out, &mut s.conv)?;
                std::mem::swap(&mut s.a, &mut s.c);
            }
            let lat = &mut s.laterals[l];
            lat.resize(dims[1] * dims[2] * c.lift_dim, 0.0);
            self.lateral[l].forward(isa, &s.a[..n], dims, None, lat, &mut s.conv)?;
            level_dims.push(dims);
        }
        // FLoSP lifting.
        project_into(&self.cfg.grid, c, p, tr, &mut s.projected);
        let ldims = c.lift_grid;
        let lvox: usize = ldims.iter().product();
        let lifted = grow(&mut s.lifted, lvox * c.lift_dim);
        lift::lift(&s.projected, &s.laterals, level_dims, c.lift_dim, lifted);
        // 3D encoder-decoder.
        let [u0, u1] = c.unet;
        let e0 = grow(&mut s.e0, lvox * u0);
        self.enc0
            .forward(isa, lifted, ldims, None, e0, &mut s.conv)?;
        let half = self.down.output_dims(ldims);
        let hvox: usize = half.iter().product();
        let d = grow(&mut s.a, hvox * u1);
        self.down.forward(isa, e0, ldims, None, d, &mut s.conv)?;
        let e1 = grow(&mut s.b, hvox * u1);
        self.enc1
            .forward(isa, &s.a[..hvox * u1], half, None, e1, &mut s.conv)?;
        let up = grow(&mut s.c, lvox * u0);
        let skip = Residual {
            data: &s.e0[..lvox * u0],
            at: ResidualAt::AfterActivation,
        };
        self.up
            .forward(isa, &s.b[..hvox * u1], half, Some(skip), up, &mut s.conv)?;
        let dec = grow(&mut s.a, lvox * u0);
        self.dec0
            .forward(isa, &s.c[..lvox * u0], ldims, None, dec, &mut s.conv)?;
        self.head
            .forward(isa, &s.a[..lvox * u0], ldims, labels, &mut s.conv)
    }
}
