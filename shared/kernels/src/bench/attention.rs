//! Benchmark cases of the attention kernels at model shapes.
//!
//! - Self-attention of the DiT refiner (DiT-B/2: 12 heads of 64): 5184 tokens (the 144 x 144
//!   composed triplane, patch 2) and 1296 tokens, Q, K, V read in place from a fused QKV
//!   projection output `[N, 3 * 768]`.
//! - Cross-attention of the VecSet-style encoder: 20,480 triplane queries over 100,000 voxel
//!   tokens, one head of 64.
//! - The paper encoder's global cross-attention (`encoder`): its 20,480 triplane queries and 8
//!   heads of 32 over 25,000 voxel tokens (a frame has ~556k; the rate per FLOP is the same and
//!   the call stays short).
//!
//! Work = `4 * Nq * Nk * Dh * H` FLOPs (`Q K^T` and `P V`); the softmax is not counted. f32 cases
//! compare against the f32 FMA peak, bf16 cases (bf16 inputs, [`Precision::Bf16`]) against the
//! `vdpbf16ps` peak.

use super::{Case, PeakKind};
use crate::Isa;
use crate::attention::{Attention, Element, KeyMask, Precision, Tokens, TokensMut, bf16};

/// Deterministic pseudo-random values in [-amplitude, amplitude).
fn values(len: usize, seed: u32, amplitude: f32) -> Vec<f32> {
    let mut v = super::probe::values(len, seed);
    v.iter_mut().for_each(|x| *x *= amplitude);
    v
}

/// Inputs and buffers of one case, made on the harness's warm-up call.
struct State<T> {
    attn: Attention,
    isa: Isa,
    q: Vec<T>,
    kv: Option<(Vec<T>, Vec<T>)>,
    out: Vec<f32>,
    workspace: Vec<f32>,
}

impl<T: Element> State<T> {
    /// Self-attention reads Q, K and V in place from one fused `[N, 3 * H * Dh]` matrix
    /// (`kv == None`); cross-attention has separate K and V.
    fn new(attn: Attention, convert: fn(f32) -> T) -> Self {
        let isa = Isa::active();
        let width = attn.width();
        let make = |len, seed| {
            values(len, seed, 1.5)
                .into_iter()
                .map(convert)
                .collect::<Vec<T>>()
        };
        let fused = attn.keys == attn.queries;
        let q = make(attn.queries * width * if fused { 3 } else { 1 }, 1);
        let kv = (!fused).then(|| (make(attn.keys * width, 2), make(attn.keys * width, 3)));
        State {
            attn,
            isa,
            q,
            kv,
            out: vec![0.0; attn.queries * width],
            workspace: vec![0.0; attn.workspace_len(isa)],
        }
    }

    fn run(&mut self) {
        let width = self.attn.width();
        let (q, k, v) = match &self.kv {
            None => {
                let stride = 3 * width;
                let q = &self.q;
                (
                    Tokens::new(&q[..], stride),
                    Tokens::new(&q[width..], stride),
                    Tokens::new(&q[2 * width..], stride),
                )
            }
            Some((k, v)) => (
                Tokens::new(&self.q[..], width),
                Tokens::new(&k[..], width),
                Tokens::new(&v[..], width),
            ),
        };
        let out = TokensMut::new(&mut self.out, width);
        self.attn
            .run(self.isa, q, k, v, KeyMask::All, out, &mut self.workspace)
            .expect("benchmark shapes are valid");
    }
}

fn case(
    name: &'static str,
    (heads, head_dim): (usize, usize),
    queries: usize,
    keys: usize,
    bf16_case: bool,
) -> Case {
    let attn = Attention::new(heads, head_dim, queries, keys);
    let shape = format!("{name} Nq={queries} Nk={keys} H={heads} Dh={head_dim}");
    if bf16_case {
        let attn = attn.with_precision(Precision::Bf16);
        let init = move || State::<bf16>::new(attn, bf16::from_f32);
        Case::lazy(
            "attention",
            "bf16",
            shape,
            attn.flops(),
            PeakKind::Bf16Dot,
            init,
            |s| s.run(),
        )
    } else {
        let init = move || State::<f32>::new(attn, |x| x);
        Case::lazy(
            "attention",
            "f32",
            shape,
            attn.flops(),
            PeakKind::F32Fma,
            init,
            |s| s.run(),
        )
    }
}

/// The attention cases at model shapes, f32 and bf16.
pub fn cases() -> Vec<Case> {
    let mut cases = Vec::new();
    for bf16_case in [false, true] {
        cases.push(case("self", (12, 64), 1296, 1296, bf16_case));
        cases.push(case("self", (12, 64), 5184, 5184, bf16_case));
        cases.push(case("cross", (1, 64), 20_480, 100_000, bf16_case));
        cases.push(case("encoder", (8, 32), 20_480, 25_000, bf16_case));
    }
    cases
}
