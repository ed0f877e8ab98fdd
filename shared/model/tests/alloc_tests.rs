//! Heap allocations of the forward passes, counted by a counting global allocator: once the
//! first frame has grown the scratch buffers, a frame of the same size allocates nothing in any
//! stage (coarse predictor, VAE encoder global and local, DiT sampler, decoder), f32 and bf16.
//!
//! On a 1-thread pool, so the count is exact: with more threads the kernels' per-thread
//! workspaces grow on whichever worker first runs their largest task, which work stealing may
//! postpone to any later frame (a one-time growth per thread, not a per-frame allocation).
//! One `#[test]` only: the counter is process-wide, so no other test may run beside it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use flowssc_kernels::Isa;
use flowssc_model::coarse::CoarsePredictor;
use flowssc_model::config::{AttentionMode, RuntimeDtype};
use flowssc_model::nn::Loader;
use flowssc_model::refiner::Refiner;
use flowssc_model::vae::Decoder;
use flowssc_model::{ModelConfig, WeightFile};
use safetensors::{Dtype, SafeTensors};

/// Counts every allocation and reallocation, then defers to the system allocator.
struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every method forwards to `System` with the caller's arguments unchanged, so the
// `GlobalAlloc` contract holds exactly as it does for `System`.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged (see the impl).
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made while `f` runs (on any thread).
fn count<T>(f: impl FnOnce() -> T) -> (usize, T) {
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let out = f();
    (ALLOCATIONS.load(Ordering::SeqCst) - before, out)
}

/// The fixture's network image and projection (`input.image`, `input.P`, `input.Tr`): a frame
/// whose coarse prediction has tokens.
struct Frame {
    image: Vec<f32>,
    p: [[f64; 4]; 3],
    tr: [[f64; 4]; 3],
}

impl Frame {
    fn load() -> Self {
        let bytes = std::fs::read(data("tiny_fixtures.safetensors")).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let f32s = |name: &str| -> Vec<f32> {
            let view = st.tensor(name).unwrap();
            assert_eq!(view.dtype(), Dtype::F32, "{name}");
            view.data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        };
        let mat = |name: &str| -> [[f64; 4]; 3] {
            let view = st.tensor(name).unwrap();
            assert_eq!(view.dtype(), Dtype::F64, "{name}");
            let v: Vec<f64> = view
                .data()
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                .collect();
            std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c]))
        };
        Frame {
            image: f32s("input.image"),
            p: mat("input.P"),
            tr: mat("input.Tr"),
        }
    }
}

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// The networks of one tiny model.
struct Model {
    coarse: CoarsePredictor,
    refiner: Refiner,
    decoder: Decoder,
    labels: Vec<u8>,
    refined: Vec<u8>,
    latent: Vec<f32>,
}

impl Model {
    fn new(cfg: &ModelConfig) -> Self {
        let file = WeightFile::open_validated(&data("tiny_seed0.safetensors"), cfg).unwrap();
        let loader = Loader::new(&file, cfg.runtime_dtype());
        Model {
            coarse: CoarsePredictor::new(cfg, &loader).unwrap(),
            refiner: Refiner::new(cfg, &loader).unwrap(),
            decoder: Decoder::new(cfg, &loader).unwrap(),
            labels: vec![0; cfg.num_voxels()],
            refined: vec![0; cfg.num_voxels()],
            latent: vec![0.0; cfg.num_queries() * cfg.triplane.channels],
        }
    }

    /// Allocations of (coarse, refine, decode) for one frame.
    fn frame(&mut self, input: &Frame, frame_id: u64) -> [usize; 3] {
        let isa = Isa::active();
        let (coarse, ()) = count(|| {
            self.coarse
                .forward_normalised(isa, &input.image, &input.p, &input.tr, &mut self.labels)
                .unwrap()
        });
        let (refine, stats) = count(|| {
            self.refiner
                .refine(isa, &self.labels, 2, 0, frame_id, &mut self.latent)
                .unwrap()
        });
        assert!(stats.tokens > 0, "the test frame must have encoder tokens");
        let (decode, ()) = count(|| {
            self.decoder
                .forward(isa, &self.latent, &mut self.refined)
                .unwrap()
        });
        [coarse, refine, decode]
    }
}

#[test]
fn a_warm_frame_allocates_nothing_in_any_stage() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let input = Frame::load();
    pool.install(|| {
        for dtype in [RuntimeDtype::F32, RuntimeDtype::Bf16] {
            for mode in [AttentionMode::Global, AttentionMode::Local] {
                let mut cfg = ModelConfig::preset("tiny").unwrap();
                cfg.runtime.dtype = dtype.into();
                cfg.vae.encoder.attention = mode;
                let mut model = Model::new(&cfg);
                // The first frame grows every buffer; the next ones must not allocate.
                let first = model.frame(&input, 0);
                assert!(
                    first.iter().all(|&n| n > 0),
                    "the counter counts: {first:?}"
                );
                let warm = model.frame(&input, 1);
                assert_eq!(
                    warm,
                    [0, 0, 0],
                    "{dtype:?} {mode:?}: allocations of a warm frame (coarse, refine, decode)"
                );
            }
        }
    });
}
