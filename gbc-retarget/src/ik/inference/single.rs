//! One pose through the network (the streaming use): activations token-major, `[token]
//! [feature]`, with the vectors along the features instead of across poses. A chunk of
//! [`CHUNK`] lanes would spend 15 of its 16 lanes on nothing for one pose, and libtorch
//! spends most of a single pose's forward in operator dispatch.
//!
//! Every scalar goes through the same operations in the same order as in the chunk path (a
//! lane there is one pose's scalar code), so the answer is the same bits as the pose's answer
//! in any batch: only the direction of the vectors differs. The matrix products keep each
//! output's chain `b (+ y) + sum_k x_k w_k` in `k` order, attention scores their chain over a
//! head's features, softmax and mean pooling their sums in token order.
//!
//! Each activation row is padded to whole vectors of [`CHUNK`] features, and the weights are
//! packed to match, so the register tiles touch only whole vectors at constant offsets: with a
//! partial vector at a row's end (56 = 3.5 x 16) LLVM kept the tiles as scalars spilled to the
//! stack, 3-10x slower in the versions tried (`perf annotate`).

use super::{CHUNK, IkInference, Isa, T, V, ZERO, add, exp, fma, gelu};
use crate::ik::network::{
    BlockWeights, LAYER_NORM_EPS, LayerNormWeights, LinearWeights, NetworkWeights, Pooling,
};

/// `n` rounded up to whole vectors.
fn padded(n: usize) -> usize {
    n.div_ceil(CHUNK) * CHUNK
}

/// The vector at `s[at..at + CHUNK]`.
#[inline(always)]
fn vec_at(s: &[f32], at: usize) -> &V {
    s[at..at + CHUNK]
        .try_into()
        .expect("a slice of CHUNK values")
}

#[inline(always)]
fn vec_at_mut(s: &mut [f32], at: usize) -> &mut V {
    (&mut s[at..at + CHUNK])
        .try_into()
        .expect("a slice of CHUNK values")
}

/// A linear map's weights for the one-pose path: `w[k][block]` is the vector of outputs
/// `CHUNK block ..` for input `k` (the last block zero-padded).
#[derive(Clone, Debug)]
pub(super) struct PackedLinear {
    inp: usize,
    blocks: usize,
    w: Vec<V>,
    b: Vec<V>,
}

impl PackedLinear {
    fn new(l: &LinearWeights) -> Self {
        let blocks = l.out.div_ceil(CHUNK);
        let lanes = |row: &[f32], nb: usize| -> V {
            std::array::from_fn(|j| row.get(nb * CHUNK + j).copied().unwrap_or(0.0))
        };
        let mut w = Vec::with_capacity(l.inp * blocks);
        for row in l.w_t.chunks_exact(l.out) {
            w.extend((0..blocks).map(|nb| lanes(row, nb)));
        }
        PackedLinear {
            inp: l.inp,
            blocks,
            w,
            b: (0..blocks).map(|nb| lanes(&l.b, nb)).collect(),
        }
    }

    /// The padded output width (the row stride of the output).
    fn stride(&self) -> usize {
        self.blocks * CHUNK
    }
}

/// Every linear map of the network, packed (built on the first [`IkInference::forward_one`]).
#[derive(Clone, Debug)]
pub(super) struct Packed {
    /// `qkv`, `out`, `ff1`, `ff2` of each block.
    blocks: Vec<[PackedLinear; 4]>,
    head: PackedLinear,
}

impl Packed {
    pub(super) fn new(w: &NetworkWeights) -> Self {
        Packed {
            blocks: w
                .blocks
                .iter()
                .map(|b| [&b.qkv, &b.out, &b.ff1, &b.ff2].map(PackedLinear::new))
                .collect(),
            head: PackedLinear::new(&w.head),
        }
    }
}

/// Activations of one pose, rows padded: `x`, `h`, `att` `[T][sd]`, `qkv` `[T][sq]`, `ff`
/// `[T][sf]`.
struct Buffers {
    pose: Vec<f32>,
    x: Vec<f32>,
    h: Vec<f32>,
    qkv: Vec<f32>,
    att: Vec<f32>,
    ff: Vec<f32>,
    /// The head's input: the final `h` unpadded (flatten) or pooled.
    flat: Vec<f32>,
    /// A head's keys transposed `[dh][T]`, and one query's output `[dh]`.
    kt: Vec<f32>,
    o: Vec<f32>,
    out: Vec<f32>,
    sd: usize,
    sq: usize,
    sf: usize,
}

impl IkInference {
    /// One pose (`22 x 3` axis-angle values) -> `dof` joint positions in `out`: the same bits
    /// as [`IkInference::forward`] gives the pose in any batch, at a sixteenth of a chunk's
    /// arithmetic. Panics if the lengths are not 66 and `dof`.
    pub fn forward_one(&self, pose: &[f32], out: &mut [f32]) {
        assert_eq!(pose.len(), 3 * T, "a pose is 22 x 3 values");
        assert_eq!(out.len(), self.w.num_dofs, "out must be dof long");
        self.one_on(self.isa, pose, out)
    }

    pub(super) fn one_on(&self, isa: Isa, pose: &[f32], out: &mut [f32]) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::detect` (or `Isa::available`, in tests) saw the CPU's features.
            Isa::Avx512 => unsafe { self.one_avx512(pose, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { self.one_avx2(pose, out) },
            Isa::Generic => self.one_impl::<4>(pose, out),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
    unsafe fn one_avx512(&self, pose: &[f32], out: &mut [f32]) {
        // Tiles of 8 tokens: 8 of the 32 registers accumulate.
        self.one_impl::<8>(pose, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn one_avx2(&self, pose: &[f32], out: &mut [f32]) {
        // A vector is two of AVX2's 16 registers: tiles of 4 tokens keep 8 accumulators, the
        // weight vector and the broadcast input in registers.
        self.one_impl::<4>(pose, out)
    }

    #[inline(always)]
    fn one_impl<const TB: usize>(&self, pose: &[f32], out: &mut [f32]) {
        let w = &self.w;
        let packed = self.packed.get_or_init(|| Packed::new(w));
        let (d, f, nt) = (w.d_model, w.token_features, w.groups.len());
        let (sd, sq, sf) = (padded(d), padded(3 * d), padded(self.ffn));
        let mut b = Buffers {
            pose: vec![0.0; nt * f],
            x: vec![0.0; nt * sd],
            h: vec![0.0; nt * sd],
            qkv: vec![0.0; nt * sq],
            att: vec![0.0; nt * sd],
            ff: vec![0.0; nt * sf],
            flat: vec![0.0; packed.head.inp],
            kt: vec![0.0; d / w.heads * nt],
            o: vec![0.0; d / w.heads],
            out: vec![0.0; packed.head.stride()],
            sd,
            sq,
            sf,
        };
        let (joints, jf) = (self.joint_features(pose), w.joint_features);
        for (t, g) in w.groups.iter().enumerate() {
            for (slot, &j) in g.iter().enumerate() {
                let at = t * f + slot * jf;
                b.pose[at..at + jf].copy_from_slice(&joints[j][..jf]);
            }
        }
        // Token embedding plus the positional embedding (a few thousand flops: plain loops).
        for t in 0..nt {
            let xt = &mut b.x[t * sd..t * sd + d];
            xt.copy_from_slice(&w.pos[t * d..(t + 1) * d]);
            let feats = &b.pose[t * f..(t + 1) * f];
            match &w.joint_embed {
                Some(je) => {
                    for (k, &v) in feats.iter().enumerate() {
                        let wr = &je[(t * f + k) * d..(t * f + k + 1) * d];
                        for (a, &wc) in xt.iter_mut().zip(wr) {
                            *a = wc.mul_add(v, *a);
                        }
                    }
                }
                None => {
                    for (a, &bc) in xt.iter_mut().zip(&w.embed.b) {
                        *a += bc;
                    }
                    for (k, &v) in feats.iter().enumerate() {
                        let wr = &w.embed.w_t[k * d..(k + 1) * d];
                        for (a, &wc) in xt.iter_mut().zip(wr) {
                            *a = wc.mul_add(v, *a);
                        }
                    }
                }
            }
        }
        for (blk, lin) in w.blocks.iter().zip(&packed.blocks) {
            self.block_one::<TB>(blk, lin, &mut b);
        }
        layer_norm_one(&b.x, &w.ln, d, sd, &mut b.h);
        match w.pooling {
            Pooling::Flatten => {
                for t in 0..nt {
                    b.flat[t * d..(t + 1) * d].copy_from_slice(&b.h[t * sd..t * sd + d]);
                }
            }
            Pooling::Mean => {
                for c in 0..d {
                    let mut acc = 0.0;
                    for t in 0..nt {
                        acc += b.h[t * sd + c];
                    }
                    b.flat[c] = acc / nt as f32;
                }
            }
        }
        linear_one::<TB>(&b.flat, 0, 1, &packed.head, &mut b.out, false);
        out.copy_from_slice(&b.out[..w.num_dofs]);
    }

    /// One pre-LayerNorm encoder block on `b.x`, in place.
    #[inline(always)]
    fn block_one<const TB: usize>(
        &self,
        blk: &BlockWeights,
        lin: &[PackedLinear; 4],
        b: &mut Buffers,
    ) {
        let [qkv_w, out_w, ff1_w, ff2_w] = lin;
        let d = self.w.d_model;
        let nt = self.w.groups.len();
        let heads = self.w.heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let (sd, sq, sf) = (b.sd, b.sq, b.sf);
        layer_norm_one(&b.x, &blk.ln1, d, sd, &mut b.h);
        linear_one::<TB>(&b.h, sd, nt, qkv_w, &mut b.qkv, false);
        let (qkv, kt, o) = (&b.qkv, &mut b.kt, &mut b.o);
        // A head's keys transposed, `[feature][token]`: the scores of a query against all
        // keys are then one vector chain over the features.
        let mut s_all = [0.0f32; T];
        let s = &mut s_all[..nt];
        for hd in 0..heads {
            let (qo, ko, vo) = (hd * dh, d + hd * dh, 2 * d + hd * dh);
            for j in 0..nt {
                for c in 0..dh {
                    kt[c * nt + j] = qkv[j * sq + ko + c];
                }
            }
            for i in 0..nt {
                s.fill(0.0);
                let qi = &qkv[i * sq + qo..i * sq + qo + dh];
                for (c, &q) in qi.iter().enumerate() {
                    for (sj, &k) in s.iter_mut().zip(&kt[c * nt..(c + 1) * nt]) {
                        *sj = q.mul_add(k, *sj);
                    }
                }
                let mut m = s[0];
                for &sj in &s[1..] {
                    m = if sj > m { sj } else { m };
                }
                for sj in s.iter_mut() {
                    *sj = exp((*sj - m) * scale);
                }
                let mut sum = 0.0f32;
                for &sj in s.iter() {
                    sum += sj;
                }
                let inv = 1.0 / sum;
                o.fill(0.0);
                for (j, &sj) in s.iter().enumerate() {
                    let v = &qkv[j * sq + vo..j * sq + vo + dh];
                    for (a, &vc) in o.iter_mut().zip(v) {
                        *a = sj.mul_add(vc, *a);
                    }
                }
                for (a, &oc) in b.att[i * sd + qo..i * sd + qo + dh]
                    .iter_mut()
                    .zip(o.iter())
                {
                    *a = oc * inv;
                }
            }
        }
        // x += att W_out + b_out.
        linear_one::<TB>(&b.att, sd, nt, out_w, &mut b.x, true);
        layer_norm_one(&b.x, &blk.ln2, d, sd, &mut b.h);
        linear_one::<TB>(&b.h, sd, nt, ff1_w, &mut b.ff, false);
        for v in b.ff.iter_mut() {
            *v = gelu(*v);
        }
        linear_one::<TB>(&b.ff, sf, nt, ff2_w, &mut b.x, true);
    }
}

/// LayerNorm over the `d` features of each row (stride `s`) of `x` into `y`, the chunk path's
/// order; the padding of `y` is left as it is.
#[inline(always)]
fn layer_norm_one(x: &[f32], ln: &LayerNormWeights, d: usize, s: usize, y: &mut [f32]) {
    for (xt, yt) in x.chunks_exact(s).zip(y.chunks_exact_mut(s)) {
        let xt = &xt[..d];
        let mut sum = 0.0f32;
        for &v in xt {
            sum += v;
        }
        let mean = sum / d as f32;
        let mut var = 0.0f32;
        for &v in xt {
            let e = v - mean;
            var = e.mul_add(e, var);
        }
        let inv = 1.0 / (var / d as f32 + LAYER_NORM_EPS).sqrt();
        for (((yv, &xv), &g), &bb) in yt[..d].iter_mut().zip(xt).zip(&ln.w).zip(&ln.b) {
            *yv = ((xv - mean) * inv).mul_add(g, bb);
        }
    }
}

/// `y = x W + b` (or `y += x W + b` with `accumulate`) for `tokens` rows of one pose: `x` is
/// `[tokens][sx]` (`sx` 0 for a single row), `y` `[tokens][l.stride()]`, both padded.
#[inline(always)]
fn linear_one<const TB: usize>(
    x: &[f32],
    sx: usize,
    tokens: usize,
    l: &PackedLinear,
    y: &mut [f32],
    accumulate: bool,
) {
    let mut t = 0;
    while t + TB <= tokens {
        rows_one::<TB>(x, sx, t, l, y, accumulate);
        t += TB;
    }
    while t + 2 <= tokens {
        rows_one::<2>(x, sx, t, l, y, accumulate);
        t += 2;
    }
    while t < tokens {
        rows_one::<1>(x, sx, t, l, y, accumulate);
        t += 1;
    }
}

/// Rows `t0..t0 + TB`, each output block in a register tile of `TB` vectors over the whole
/// `inp` loop: each weight vector is loaded once for the `TB` rows.
#[inline(always)]
fn rows_one<const TB: usize>(
    x: &[f32],
    sx: usize,
    t0: usize,
    l: &PackedLinear,
    y: &mut [f32],
    accumulate: bool,
) {
    let (k, sy) = (l.inp, l.stride());
    for nb in 0..l.blocks {
        let mut acc = [ZERO; TB];
        for (tb, a) in acc.iter_mut().enumerate() {
            *a = l.b[nb];
            if accumulate {
                add(vec_at(y, (t0 + tb) * sy + nb * CHUNK), a);
            }
        }
        // Rows sliced once, so that the loop over the inputs carries no bounds checks.
        let xs: [&[f32]; TB] = std::array::from_fn(|tb| &x[(t0 + tb) * sx..(t0 + tb) * sx + k]);
        for (kk, wrow) in l.w.chunks_exact(l.blocks).enumerate() {
            let wv = &wrow[nb];
            for (a, xr) in acc.iter_mut().zip(&xs) {
                fma(xr[kk], wv, a);
            }
        }
        for (tb, a) in acc.iter().enumerate() {
            *vec_at_mut(y, (t0 + tb) * sy + nb * CHUNK) = *a;
        }
    }
}
