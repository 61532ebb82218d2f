//! The IK network's forward pass on the CPU without libtorch: what
//! [`crate::ik::train::IkModel::predict`] runs for batches (dataset conversion, evaluation);
//! single poses (streaming) take [`IkInference::forward_one`] (the module `single`).
//!
//! Why not libtorch: the network is 5 limb tokens (22 with a token per joint) of width 56, so
//! each of its ~20 operators per layer is a few microseconds of arithmetic behind the same
//! order of dispatch, allocation and memory traffic (measured: 11-16 k frames/s through tch,
//! a third of that in MKL's sgemm). Here a chunk of [`CHUNK`] poses goes through the whole
//! network at once with one pose per vector lane, in buffers that stay in L2: matrix products
//! in register tiles, attention, LayerNorm and GELU as loops over whole vectors, compiled for
//! AVX-512 and for AVX2 + FMA and picked at run time; the chunks run in parallel on rayon's
//! threads. A general-purpose GEMM was the first try: the `gemm` crate ran these shapes
//! (K = 56) at AVX2 speed, and the attention and element-wise work between the products, at
//! widths of 14, 22 and 56, did not vectorise along the rows.
//!
//! Results match the tch forward to float rounding (tested) and are the same bits for a pose
//! whatever the thread count, the batch it is in and its place there: each lane's arithmetic
//! is the same. CPUs without FMA (x86 before 2013) run the same code with `fmaf` calls.

use rayon::prelude::*;

mod single;

use crate::human::skeleton::{NUM_BODY_JOINTS, parent};
use crate::ik::network::{
    BlockWeights, LAYER_NORM_EPS, LayerNormWeights, LinearWeights, NetworkWeights, Pooling,
};

/// Body joints per pose, and the most tokens a pose has (one per joint).
const T: usize = NUM_BODY_JOINTS;
/// Poses per chunk, one per vector lane: a chunk's activations are `[token][feature]` arrays of
/// `CHUNK`-wide vectors, so every operation of the network is an operation on whole vectors
/// whatever its widths (5 or 22 tokens, 14 per head, 27 DoF), and each pose's arithmetic is
/// the same wherever it sits in a batch.
pub const CHUNK: usize = 16;
type V = [f32; CHUNK];
/// Chunks of up to this many poses go pose by pose through [`IkInference::forward_one`] (the
/// same bits): a chunk costs as much whatever its poses, ~9 poses one at a time (Zen 1, AVX2:
/// 1.7 ms a chunk, 0.18 ms a pose).
const ONE_BY_ONE: usize = 8;
const ZERO: V = [0.0; CHUNK];

/// The IK network's weights, laid out for [`IkInference::forward`].
#[derive(Clone, Debug)]
pub struct IkInference {
    w: NetworkWeights,
    ffn: usize,
    /// What this CPU runs, looked up once here rather than per chunk.
    isa: Isa,
    /// The weights repacked for [`IkInference::forward_one`], on its first call.
    packed: std::sync::OnceLock<single::Packed>,
}

/// The instruction sets a chunk can be compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Generic,
}

impl Isa {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512vl")
                && std::is_x86_feature_detected!("avx512dq")
                && std::is_x86_feature_detected!("avx512bw")
            {
                return Isa::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Generic
    }

    /// Every instruction set this CPU runs, widest first.
    #[cfg(test)]
    fn available() -> Vec<Self> {
        let mut v = vec![Isa::detect()];
        #[cfg(target_arch = "x86_64")]
        if v[0] == Isa::Avx512 {
            v.push(Isa::Avx2);
        }
        if v[0] != Isa::Generic {
            v.push(Isa::Generic);
        }
        v
    }
}

/// Per-thread activations of one chunk (`[token][feature]` vectors).
struct Workspace {
    pose: Vec<V>,
    x: Vec<V>,
    h: Vec<V>,
    qkv: Vec<V>,
    att: Vec<V>,
    ff: Vec<V>,
    pooled: Vec<V>,
    out: Vec<V>,
}

impl Workspace {
    fn new(nt: usize, f: usize, d: usize, ffn: usize, dof: usize) -> Self {
        Workspace {
            pose: vec![ZERO; nt * f],
            x: vec![ZERO; nt * d],
            h: vec![ZERO; nt * d],
            qkv: vec![ZERO; nt * 3 * d],
            att: vec![ZERO; nt * d],
            ff: vec![ZERO; nt * ffn],
            pooled: vec![ZERO; d],
            out: vec![ZERO; dof],
        }
    }
}

impl IkInference {
    pub(crate) fn new(w: NetworkWeights) -> Self {
        let ffn = w.blocks.first().map_or(0, |b| b.ff1.out);
        IkInference {
            w,
            ffn,
            isa: Isa::detect(),
            packed: std::sync::OnceLock::new(),
        }
    }

    pub fn num_dofs(&self) -> usize {
        self.w.num_dofs
    }

    /// `poses`: `B x 22 x 3` axis-angle values, row-major; returns `B x dof` joint positions.
    /// Panics if `poses.len()` is not a multiple of 66 (callers hold tensors of that shape).
    pub fn forward(&self, poses: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; poses.len() / (3 * T) * self.w.num_dofs];
        self.forward_into(poses, &mut out);
        out
    }

    /// `[B, 22, 3]` poses -> `[B, dof]` f32 joint positions (the tensor form of
    /// [`IkInference::forward`]; any float kind, CPU).
    pub fn predict(&self, pose: &tch::Tensor) -> tch::Tensor {
        let b = pose.size().first().copied().unwrap_or(0);
        let p = crate::ik::network::to_vec(pose);
        tch::Tensor::from_slice(&self.forward(&p)).view([b, self.w.num_dofs as i64])
    }

    /// [`IkInference::forward`] into `out` (`B x dof`).
    pub fn forward_into(&self, poses: &[f32], out: &mut [f32]) {
        let (pin, dof) = (3 * T, self.w.num_dofs);
        assert_eq!(poses.len() % pin, 0, "poses must be B x 22 x 3");
        assert_eq!(out.len(), poses.len() / pin * dof, "out must be B x dof");
        if poses.len() <= CHUNK * pin {
            // One chunk (the streaming case): no thread hand-off.
            self.chunk(&mut None, poses, out);
            return;
        }
        out.par_chunks_mut(CHUNK * dof)
            .zip(poses.par_chunks(CHUNK * pin))
            .for_each_init(|| None, |ws, (o, p)| self.chunk(ws, p, o));
    }

    /// One chunk of at most [`CHUNK`] poses, in the widest vector code the CPU runs; a few
    /// poses (a small batch, a batch's last chunk) one at a time, without the chunk's
    /// workspace (~0.6 MB of activations at the default size, made on the first full chunk).
    fn chunk(&self, ws: &mut Option<Workspace>, poses: &[f32], out: &mut [f32]) {
        let (pin, dof) = (3 * T, self.w.num_dofs);
        if poses.len() <= ONE_BY_ONE * pin {
            for (p, o) in poses.chunks_exact(pin).zip(out.chunks_exact_mut(dof)) {
                self.forward_one(p, o);
            }
            return;
        }
        let ws = ws.get_or_insert_with(|| {
            let w = &self.w;
            Workspace::new(w.groups.len(), w.token_features, w.d_model, self.ffn, dof)
        });
        self.chunk_on(self.isa, ws, poses, out)
    }

    fn chunk_on(&self, isa: Isa, ws: &mut Workspace, poses: &[f32], out: &mut [f32]) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::detect` (or `Isa::available`, in tests) saw the CPU's features.
            Isa::Avx512 => unsafe { self.chunk_avx512(ws, poses, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { self.chunk_avx2(ws, poses, out) },
            Isa::Generic => self.chunk_impl::<2, 4>(ws, poses, out),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    unsafe fn chunk_avx512(&self, ws: &mut Workspace, poses: &[f32], out: &mut [f32]) {
        // Register tiles of 2 x 8 accumulator vectors: 16 of the 32 registers.
        self.chunk_impl::<2, 8>(ws, poses, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn chunk_avx2(&self, ws: &mut Workspace, poses: &[f32], out: &mut [f32]) {
        // A 16-lane vector is two of AVX2's 16 registers: tiles of 1 token x 6 outputs keep
        // 12 accumulators, the token's input vector and the broadcast weight in registers.
        // 2 x 4 (16 accumulators, no register left for the operands) ran 4.6-5.4 k against
        // 5.9 k frames/s on one Zen 1 core (`bench-ik`, 2026-12-24).
        self.chunk_impl::<1, 6>(ws, poses, out)
    }

    /// The whole network for `b <= CHUNK` poses. Plain loops over vectors, inlined into the
    /// feature-specific copies above so that the compiler vectorises them for each. `TB` x
    /// `NB` (tokens x output columns per register tile) changes only the tiling, not any
    /// sum's order: every copy gives the same bits.
    #[inline(always)]
    fn chunk_impl<const TB: usize, const NB: usize>(
        &self,
        ws: &mut Workspace,
        poses: &[f32],
        out: &mut [f32],
    ) {
        let w = &self.w;
        let (d, f, nt) = (w.d_model, w.token_features, w.groups.len());
        let b = poses.len() / (3 * T);
        // Token features into lanes; lanes past `b`, and a patch's empty slots, stay zero
        // (their results are dropped).
        ws.pose.fill(ZERO);
        for (l, p) in poses.chunks_exact(3 * T).enumerate() {
            let joints = self.joint_features(p);
            for (t, g) in w.groups.iter().enumerate() {
                for (slot, &j) in g.iter().enumerate() {
                    let at = t * f + slot * w.joint_features;
                    for (k, &v) in joints[j][..w.joint_features].iter().enumerate() {
                        ws.pose[at + k][l] = v;
                    }
                }
            }
        }
        // Token embedding plus the positional embedding.
        for t in 0..nt {
            for c in 0..d {
                let mut acc = splat(w.pos[t * d + c]);
                match &w.joint_embed {
                    Some(je) => {
                        for k in 0..f {
                            fma(je[(t * f + k) * d + c], &ws.pose[t * f + k], &mut acc);
                        }
                    }
                    None => {
                        add_scalar(w.embed.b[c], &mut acc);
                        for k in 0..f {
                            fma(w.embed.w_t[k * d + c], &ws.pose[t * f + k], &mut acc);
                        }
                    }
                }
                ws.x[t * d + c] = acc;
            }
        }
        for blk in &w.blocks {
            self.block::<TB, NB>(blk, ws);
        }
        layer_norm(&ws.x, &w.ln, d, &mut ws.h);
        match w.pooling {
            // The flattened readout is `h` as one token of `T d` features.
            Pooling::Flatten => linear::<TB, NB>(&ws.h, 1, &w.head, &mut ws.out, false),
            Pooling::Mean => {
                for c in 0..d {
                    let mut acc = ZERO;
                    for t in 0..nt {
                        add(&ws.h[t * d + c], &mut acc);
                    }
                    ws.pooled[c] = acc.map(|v| v / nt as f32);
                }
                linear::<TB, NB>(&ws.pooled, 1, &w.head, &mut ws.out, false)
            }
        }
        let dof = w.num_dofs;
        for (l, o) in out.chunks_exact_mut(dof).enumerate().take(b) {
            for (o, v) in o.iter_mut().zip(&ws.out) {
                *o = v[l];
            }
        }
    }

    /// One pre-LayerNorm encoder block on `ws.x`, in place.
    #[inline(always)]
    fn block<const TB: usize, const NB: usize>(&self, blk: &BlockWeights, ws: &mut Workspace) {
        let d = self.w.d_model;
        let nt = self.w.groups.len();
        let heads = self.w.heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        layer_norm(&ws.x, &blk.ln1, d, &mut ws.h);
        linear::<TB, NB>(&ws.h, nt, &blk.qkv, &mut ws.qkv, false);
        // Self-attention among a pose's tokens: token i's features are [q | k | v], each
        // `heads x dh`. (Register tiles over several queries or keys, as in `tile`, compiled
        // to scalar code here: measured 3x slower.)
        let qkv = &ws.qkv;
        let mut s_all = [ZERO; T];
        let s = &mut s_all[..nt];
        for hd in 0..heads {
            let (qo, ko, vo) = (hd * dh, d + hd * dh, 2 * d + hd * dh);
            for i in 0..nt {
                // Two keys at a time: each query vector loaded once for both, two
                // independent accumulation chains (an odd count ends with one).
                let qi = &qkv[i * 3 * d + qo..i * 3 * d + qo + dh];
                let key = |j: usize| &qkv[j * 3 * d + ko..j * 3 * d + ko + dh];
                let mut pairs = s.chunks_exact_mut(2);
                for (j, sj) in pairs.by_ref().enumerate() {
                    let (k0, k1) = (key(2 * j), key(2 * j + 1));
                    let (mut a0, mut a1) = (ZERO, ZERO);
                    for ((q, k0), k1) in qi.iter().zip(k0).zip(k1) {
                        mul_acc(q, k0, &mut a0);
                        mul_acc(q, k1, &mut a1);
                    }
                    sj[0] = a0;
                    sj[1] = a1;
                }
                if let [last] = pairs.into_remainder() {
                    let mut a = ZERO;
                    for (q, k) in qi.iter().zip(key(nt - 1)) {
                        mul_acc(q, k, &mut a);
                    }
                    *last = a;
                }
                let mut m = s[0];
                for sj in &s[1..] {
                    for l in 0..CHUNK {
                        // Not `f32::max`: its NaN rule costs two more instructions a lane.
                        m[l] = if sj[l] > m[l] { sj[l] } else { m[l] };
                    }
                }
                let mut sum = ZERO;
                for sj in s.iter_mut() {
                    for l in 0..CHUNK {
                        sj[l] = exp((sj[l] - m[l]) * scale);
                        sum[l] += sj[l];
                    }
                }
                let inv = sum.map(|v| 1.0 / v);
                // Two output features at a time (each weight vector loaded once for both);
                // an odd `dh` ends with one.
                let mut c = 0;
                while c < dh {
                    let two = c + 1 < dh;
                    let (mut a0, mut a1) = (ZERO, ZERO);
                    for (j, sj) in s.iter().enumerate() {
                        let v = &qkv[j * 3 * d + vo + c..];
                        mul_acc(sj, &v[0], &mut a0);
                        if two {
                            mul_acc(sj, &v[1], &mut a1);
                        }
                    }
                    let o = &mut ws.att[i * d + qo + c..];
                    for l in 0..CHUNK {
                        o[0][l] = a0[l] * inv[l];
                    }
                    if two {
                        for l in 0..CHUNK {
                            o[1][l] = a1[l] * inv[l];
                        }
                    }
                    c += 2;
                }
            }
        }
        // x += att W_out + b_out.
        linear::<TB, NB>(&ws.att, nt, &blk.out, &mut ws.x, true);
        layer_norm(&ws.x, &blk.ln2, d, &mut ws.h);
        linear::<TB, NB>(&ws.h, nt, &blk.ff1, &mut ws.ff, false);
        for v in ws.ff.iter_mut() {
            for x in v.iter_mut() {
                *x = gelu(*x);
            }
        }
        linear::<TB, NB>(&ws.ff, nt, &blk.ff2, &mut ws.x, true);
    }

    /// Each body joint's features for one pose (`22 x 3` axis-angle values): its rotation
    /// vector and/or its position ([`body_positions`]), the first `joint_features` of each
    /// row.
    #[inline(always)]
    fn joint_features(&self, pose: &[f32]) -> [[f32; 6]; T] {
        let w = &self.w;
        let rot = w.tokens.has_rotation();
        let mut out = [[0.0; 6]; T];
        if rot {
            for (j, o) in out.iter_mut().enumerate() {
                o[..3].copy_from_slice(&pose[j * 3..j * 3 + 3]);
            }
        }
        if let Some(off) = &w.fk_offsets {
            let at = if rot { 3 } else { 0 };
            for (o, x) in out.iter_mut().zip(body_positions(pose, off).iter()) {
                o[at..at + 3].copy_from_slice(x);
            }
        }
        out
    }
}

/// Pelvis-relative positions of the 22 body joints of one pose (`22 x 3` rotation vectors,
/// joint 0 the root orientation) on rest offsets `22 x 3`: the human FK of
/// [`crate::ik::network::body_positions`], per pose in f64 (a few hundred flops, ~2 % of the
/// network's).
pub(crate) fn body_positions(pose: &[f32], offsets: &[f32]) -> [[f32; 3]; T] {
    use glam::{DMat3, DVec3};
    let v =
        |s: &[f32], j: usize| DVec3::new(s[3 * j] as f64, s[3 * j + 1] as f64, s[3 * j + 2] as f64);
    let rodrigues = |a: DVec3| {
        let th = a.length();
        if th < 1e-8 {
            DMat3::IDENTITY
        } else {
            DMat3::from_axis_angle(a / th, th)
        }
    };
    let mut rot = [DMat3::IDENTITY; T];
    let mut pos = [DVec3::ZERO; T];
    let mut out = [[0.0; 3]; T];
    rot[0] = rodrigues(v(pose, 0));
    for j in 1..T {
        let p = parent(j).unwrap_or(0);
        pos[j] = pos[p] + rot[p] * v(offsets, j);
        rot[j] = rot[p] * rodrigues(v(pose, j));
        out[j] = pos[j].as_vec3().to_array();
    }
    out
}

#[inline(always)]
fn splat(a: f32) -> V {
    [a; CHUNK]
}

/// `acc += a x`.
#[inline(always)]
fn fma(a: f32, x: &V, acc: &mut V) {
    for l in 0..CHUNK {
        acc[l] = a.mul_add(x[l], acc[l]);
    }
}

/// `acc += x y`, lane by lane.
#[inline(always)]
fn mul_acc(x: &V, y: &V, acc: &mut V) {
    for l in 0..CHUNK {
        acc[l] = x[l].mul_add(y[l], acc[l]);
    }
}

#[inline(always)]
fn add(x: &V, acc: &mut V) {
    for l in 0..CHUNK {
        acc[l] += x[l];
    }
}

#[inline(always)]
fn add_scalar(a: f32, acc: &mut V) {
    for v in acc.iter_mut() {
        *v += a;
    }
}

/// LayerNorm over the `d` features of each token of `x` into `y`.
#[inline(always)]
fn layer_norm(x: &[V], ln: &LayerNormWeights, d: usize, y: &mut [V]) {
    for (xt, yt) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)) {
        let mut mean = ZERO;
        for v in xt {
            add(v, &mut mean);
        }
        let mean = mean.map(|s| s / d as f32);
        let mut var = ZERO;
        for v in xt {
            for l in 0..CHUNK {
                let e = v[l] - mean[l];
                var[l] = e.mul_add(e, var[l]);
            }
        }
        let inv = var.map(|s| 1.0 / (s / d as f32 + LAYER_NORM_EPS).sqrt());
        for (c, yv) in yt.iter_mut().enumerate() {
            normalize(&xt[c], &mean, &inv, ln.w[c], ln.b[c], yv);
        }
    }
}

/// `y = (x - mean) inv g + b`, lane by lane.
#[inline(always)]
fn normalize(x: &V, mean: &V, inv: &V, g: f32, b: f32, y: &mut V) {
    for l in 0..CHUNK {
        y[l] = ((x[l] - mean[l]) * inv[l]).mul_add(g, b);
    }
}

/// `y = x W + b` (or `y += x W + b` with `accumulate`) for `tokens` tokens: `x` is
/// `[tokens][inp]`, `y` `[tokens][out]`.
#[inline(always)]
fn linear<const TB: usize, const NB: usize>(
    x: &[V],
    tokens: usize,
    l: &LinearWeights,
    y: &mut [V],
    accumulate: bool,
) {
    let mut t = 0;
    while t + TB <= tokens {
        linear_rows::<TB, NB>(x, t, l, y, accumulate);
        t += TB;
    }
    while t < tokens {
        linear_rows::<1, NB>(x, t, l, y, accumulate);
        t += 1;
    }
}

/// Tokens `t0..t0 + TB` of [`linear`], in register tiles of `TB x NB` vectors.
#[inline(always)]
fn linear_rows<const TB: usize, const NB: usize>(
    x: &[V],
    t0: usize,
    l: &LinearWeights,
    y: &mut [V],
    accumulate: bool,
) {
    let mut n0 = 0;
    while n0 + NB <= l.out {
        tile::<TB, NB>(x, t0, n0, l, y, accumulate);
        n0 += NB;
    }
    while n0 < l.out {
        tile::<TB, 1>(x, t0, n0, l, y, accumulate);
        n0 += 1;
    }
}

/// Outputs `n0..n0 + NB` of tokens `t0..t0 + TB`: the accumulators stay in registers over the
/// whole `inp` loop, each weight is loaded once per `TB` tokens.
#[inline(always)]
fn tile<const TB: usize, const NB: usize>(
    x: &[V],
    t0: usize,
    n0: usize,
    l: &LinearWeights,
    y: &mut [V],
    accumulate: bool,
) {
    let (k, n) = (l.inp, l.out);
    let mut acc = [[ZERO; NB]; TB];
    for (tb, a) in acc.iter_mut().enumerate() {
        for (j, aj) in a.iter_mut().enumerate() {
            *aj = splat(l.b[n0 + j]);
            if accumulate {
                add(&y[(t0 + tb) * n + n0 + j], aj);
            }
        }
    }
    let xs = &x[t0 * k..(t0 + TB) * k];
    for kk in 0..k {
        let wr = &l.w_t[kk * n + n0..kk * n + n0 + NB];
        for (tb, a) in acc.iter_mut().enumerate() {
            let xv = &xs[tb * k + kk];
            for (aj, &wj) in a.iter_mut().zip(wr) {
                fma(wj, xv, aj);
            }
        }
    }
    for (tb, a) in acc.iter().enumerate() {
        y[(t0 + tb) * n + n0..(t0 + tb) * n + n0 + NB].copy_from_slice(a);
    }
}

/// `exp(x)` for `x <= 0` (softmax after the max shift): Cody-Waite range reduction by ln 2
/// and the degree-5 minimax polynomial of Cephes' `expf`, ~1 ulp; branch-free so that it
/// vectorises.
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // Rounds to nearest without a rounding instruction (1.5 x 2^23).
    const ROUND: f32 = 12_582_912.0;
    let x = x.max(-87.0);
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    // `n` as an integer from the bits of `t` (an `as i32` cast saturates, lane by lane).
    let ni = t.to_bits().wrapping_sub(ROUND.to_bits());
    let r = (x - n * 0.693_359_4) - n * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5; // Cephes' 5.0000001201e-1, which rounds to 0.5 in f32
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(ni.wrapping_add(127) << 23)
}

/// `erf(x)`: the odd/even rational approximation on [-4, 4] used by Eigen and XLA for f32
/// (outside it erf is +-1 in f32), a few ulp; no branches, no `exp`, so it vectorises.
#[inline(always)]
fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10_f32;
    p = p * x2 + 2.770_681_4e-8;
    p = p * x2 + -2.101_024e-6;
    p = p * x2 + -5.692_506_4e-5;
    p = p * x2 + -7.349_906_3e-4;
    p = p * x2 + -2.954_600_1e-3;
    p = p * x2 + -1.609_603_3e-2;
    let mut q = -1.456_607_2e-5_f32;
    q = q * x2 + -2.133_740_6e-4;
    q = q * x2 + -1.682_827e-3;
    q = q * x2 + -7.373_329e-3;
    q = q * x2 + -1.426_474e-2;
    x * p / q
}

/// GELU with the exact (erf) form, tch's `gelu("none")`.
#[inline(always)]
fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::network::{Patches, Tokens};

    /// erf by its Taylor series in f64 (converges on [-4, 4] to ~1e-11 despite cancellation).
    fn erf_series(x: f64) -> f64 {
        let (mut term, mut sum) = (x, x);
        for n in 1..200 {
            term *= -x * x / n as f64;
            let t = term / (2 * n + 1) as f64;
            sum += t;
            if t.abs() < 1e-17 {
                break;
            }
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    /// A network of random weights (an LCG: no tch in this test).
    fn random_weights(
        d: usize,
        heads: usize,
        ffn: usize,
        dof: usize,
        pooling: Pooling,
        tokens: Tokens,
        patches: Patches,
    ) -> IkInference {
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut rnd = |n: usize, scale: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    state = state
                        .wrapping_mul(6_364_136_223_846_793_005)
                        .wrapping_add(1);
                    ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0 * scale
                })
                .collect()
        };
        // Rest offsets of ~10 cm, as a skeleton's.
        let fk_offsets = tokens.has_position().then(|| rnd(3 * T, 0.1));
        let mut lin = |inp: usize, out: usize| LinearWeights {
            inp,
            out,
            w_t: rnd(inp * out, 1.0 / (inp as f32).sqrt()),
            b: rnd(out, 0.1),
        };
        let ln = |d: usize| LayerNormWeights {
            w: (0..d).map(|i| 1.0 + 0.01 * i as f32).collect(),
            b: (0..d).map(|i| 0.02 * i as f32 - 0.3).collect(),
        };
        let blocks = (0..2)
            .map(|_| BlockWeights {
                ln1: ln(d),
                qkv: lin(d, 3 * d),
                out: lin(d, d),
                ln2: ln(d),
                ff1: lin(d, ffn),
                ff2: lin(ffn, d),
            })
            .collect();
        let groups = patches.groups();
        let nt = groups.len();
        let head_in = match pooling {
            Pooling::Flatten => nt * d,
            Pooling::Mean => d,
        };
        let jf = 3 * (tokens.has_rotation() as usize + tokens.has_position() as usize);
        let f = jf * patches.slots();
        let w = NetworkWeights {
            d_model: d,
            heads,
            num_dofs: dof,
            pooling,
            token_features: f,
            joint_features: jf,
            groups,
            fk_offsets,
            tokens,
            joint_embed: Some(lin(nt * f, d).w_t),
            embed: lin(f, d),
            pos: lin(nt, d).w_t,
            blocks,
            ln: ln(d),
            head: lin(head_in, dof),
        };
        IkInference::new(w)
    }

    /// The AVX-512, AVX2 and generic builds of a chunk give the same bits (each sum has one
    /// order, and `mul_add` is a correctly rounded FMA everywhere).
    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        for (d, heads, ffn, dof, pooling, patches) in [
            (56, 4, 112, 27, Pooling::Flatten, Patches::Joint),
            (20, 2, 36, 5, Pooling::Mean, Patches::Joint),
            (56, 4, 112, 27, Pooling::Flatten, Patches::Limb),
        ] {
            let ik = random_weights(d, heads, ffn, dof, pooling, Tokens::Rotation, patches);
            let (nt, f) = (ik.w.groups.len(), ik.w.token_features);
            let poses: Vec<f32> = (0..CHUNK * 3 * T)
                .map(|i| ((i * 7919) % 1000) as f32 * 2e-3 - 1.0)
                .collect();
            let mut want = None;
            for isa in Isa::available() {
                let mut ws = Workspace::new(nt, f, d, ffn, dof);
                let mut out = vec![0.0; CHUNK * dof];
                ik.chunk_on(isa, &mut ws, &poses, &mut out);
                assert!(out.iter().all(|v| v.is_finite()));
                match &want {
                    None => want = Some(out),
                    Some(w) => assert_eq!(w, &out, "{isa:?} differs (d {d})"),
                }
            }
        }
    }

    /// One pose through `forward_one` is the same bits as the pose in a chunk, on every
    /// instruction set, for each kind of token, readout and embedding; and `forward`, which
    /// takes the one-pose path for small batches, agrees with itself across batch sizes.
    #[test]
    fn one_pose_gives_the_bits_of_the_chunk() {
        // Short names, so that each case stays one line.
        use Patches::{Joint, Limb};
        use Pooling::{Flatten, Mean};
        use Tokens::{Position as Pos, Rotation as Rot, RotationPosition as Both};
        for (d, heads, ffn, dof, pooling, tokens, shared, patches) in [
            (56, 4, 112, 27, Flatten, Pos, false, Joint),
            (56, 4, 112, 27, Flatten, Rot, false, Joint),
            (20, 2, 36, 5, Mean, Both, false, Joint),
            (24, 4, 40, 13, Mean, Rot, true, Joint),
            (56, 4, 112, 27, Flatten, Pos, false, Limb),
            (20, 2, 36, 5, Mean, Both, true, Limb),
        ] {
            let mut ik = random_weights(d, heads, ffn, dof, pooling, tokens, patches);
            if shared {
                ik.w.joint_embed = None;
            }
            let (nt, f) = (ik.w.groups.len(), ik.w.token_features);
            let poses: Vec<f32> = (0..CHUNK * 3 * T)
                .map(|i| ((i * 7919) % 1000) as f32 * 2e-3 - 1.0)
                .collect();
            for isa in Isa::available() {
                let mut ws = Workspace::new(nt, f, d, ffn, dof);
                let mut chunk = vec![0.0; CHUNK * dof];
                ik.chunk_on(isa, &mut ws, &poses, &mut chunk);
                for (p, want) in poses.chunks_exact(3 * T).zip(chunk.chunks_exact(dof)) {
                    let mut one = vec![0.0; dof];
                    ik.one_on(isa, p, &mut one);
                    assert!(one.iter().all(|v| v.is_finite()));
                    assert_eq!(want, &one[..], "{isa:?}, {tokens:?}, {patches:?}, d {d}");
                }
            }
            let all = ik.forward(&poses);
            for b in [1, 3, ONE_BY_ONE, ONE_BY_ONE + 1, CHUNK - 1] {
                assert_eq!(
                    ik.forward(&poses[..b * 3 * T]),
                    all[..b * dof],
                    "batch of {b}"
                );
            }
            // A batch whose last chunk is small: that chunk goes one pose at a time.
            let more: Vec<f32> = poses.iter().chain(&poses[..3 * 3 * T]).copied().collect();
            let got = ik.forward(&more);
            assert_eq!(got[..CHUNK * dof], all[..], "the full chunk");
            assert_eq!(got[CHUNK * dof..], all[..3 * dof], "the last 3 poses");
        }
    }

    #[test]
    fn erf_and_exp_are_accurate_to_float_rounding() {
        let mut worst_erf: f64 = 0.0;
        for i in -6000..=6000 {
            let x = i as f32 * 1e-3;
            let want = if x.abs() > 4.0 {
                erf_series(4.0_f64.copysign(x as f64)) // erf(4) rounds to 1 in f32
            } else {
                erf_series(x as f64)
            };
            worst_erf = worst_erf.max((erf(x) as f64 - want).abs());
        }
        assert!(worst_erf < 5e-7, "erf abs error {worst_erf:e}");
        let mut worst_exp: f64 = 0.0;
        for i in 0..=8000 {
            let x = -(i as f32) * 1e-2;
            let want = (x as f64).exp();
            let rel = (exp(x) as f64 - want).abs() / want.max(1e-30);
            if want > 1e-37 {
                worst_exp = worst_exp.max(rel);
            }
        }
        assert!(worst_exp < 5e-7, "exp relative error {worst_exp:e}");
    }
}
