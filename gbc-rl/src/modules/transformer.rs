//! The building blocks of the MMTransformer, written on plain tch ops (tch has no
//! `nn.TransformerEncoder`): a parameter registry with seeded initialization, linear layers with
//! optional LoRA adapters, LayerNorm / RMSNorm, multi-head self-attention with a key-padding mask,
//! and the pre-LN encoder.
//!
//! Parameters are plain leaf tensors kept in a [`ParamStore`] under stable dotted names (not a
//! `VarStore`), drawn from a [`TrainerRng`] so that construction is reproducible and independent
//! of libtorch's global generator, and so that adapters can be added to a built network.

use tch::{Kind, Tensor};

use crate::rng::TrainerRng;

/// Named leaf tensors plus the random stream that initializes them.
#[derive(Debug)]
pub struct ParamStore {
    params: Vec<(String, Tensor)>,
    rng: TrainerRng,
}

impl ParamStore {
    pub fn new(seed: u64) -> Self {
        Self {
            params: Vec::new(),
            rng: TrainerRng::seed_from_u64(seed),
        }
    }

    fn push(&mut self, name: String, t: Tensor) -> Tensor {
        let t = t.set_requires_grad(true);
        self.params.push((name, t.shallow_clone()));
        t
    }

    /// Uniform in `+-bound`.
    pub fn uniform(&mut self, name: String, shape: &[i64], bound: f64) -> Tensor {
        let t = self.rng.uniform_tensor(shape, -bound, bound);
        self.push(name, t)
    }

    /// Normal with standard deviation `std`.
    pub fn normal(&mut self, name: String, shape: &[i64], std: f64) -> Tensor {
        let t = self.rng.normal_tensor(shape) * std;
        self.push(name, t)
    }

    pub fn constant(&mut self, name: String, shape: &[i64], value: f64) -> Tensor {
        let t = Tensor::full(shape, value, (Kind::Float, tch::Device::Cpu));
        self.push(name, t)
    }

    /// Stops gradients to every tensor created so far (a frozen teacher, a LoRA base).
    pub fn freeze_all(&self) {
        for (_, t) in &self.params {
            let _ = t.set_requires_grad(false);
        }
    }

    /// Every tensor, trainable or frozen, in creation order.
    pub fn all(&self) -> &[(String, Tensor)] {
        &self.params
    }

    /// The tensors whose name starts with `prefix` and that currently require gradients.
    pub fn trainable(&self, prefix: &str) -> Vec<(String, Tensor)> {
        self.params
            .iter()
            .filter(|(n, t)| n.starts_with(prefix) && t.requires_grad())
            .map(|(n, t)| (n.clone(), t.shallow_clone()))
            .collect()
    }
}

/// A low-rank adapter `scale * B A x` (LoRA, Hu et al. 2021): `A [r, in]` drawn like a linear
/// layer, `B [out, r]` zero so that a fresh adapter leaves the layer unchanged.
#[derive(Debug)]
pub struct Lora {
    pub a: Tensor,
    pub b: Tensor,
    pub scale: f64,
}

/// `y = x W^T + b` (PyTorch's `nn.Linear` layout and default init), with an optional adapter.
#[derive(Debug)]
pub struct Linear {
    pub name: String,
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub lora: Option<Lora>,
}

impl Linear {
    /// PyTorch's default `nn.Linear` init: weight and bias uniform in `+-1/sqrt(in)`.
    pub fn new(ps: &mut ParamStore, name: &str, input: i64, output: i64, bias: bool) -> Self {
        let bound = 1.0 / (input as f64).sqrt();
        let weight = ps.uniform(format!("{name}.weight"), &[output, input], bound);
        let bias = bias.then(|| ps.uniform(format!("{name}.bias"), &[output], bound));
        Self {
            name: name.to_string(),
            weight,
            bias,
            lora: None,
        }
    }

    pub fn input_dim(&self) -> i64 {
        self.weight.size()[1]
    }

    pub fn output_dim(&self) -> i64 {
        self.weight.size()[0]
    }

    /// Computes in `x`'s dtype: for a bf16 `x` the (f32 master) weights are cast on the fly, so
    /// their gradients come back in f32.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let k = x.kind();
        let cast = |t: &Tensor| {
            if t.kind() == k {
                t.shallow_clone()
            } else {
                t.to_kind(k)
            }
        };
        let y = x.linear(&cast(&self.weight), self.bias.as_ref().map(cast));
        match &self.lora {
            Some(l) => {
                y + x
                    .linear::<Tensor>(&cast(&l.a), None)
                    .linear::<Tensor>(&cast(&l.b), None)
                    * l.scale
            }
            None => y,
        }
    }

    /// `forward` with the product computed in bfloat16 when `bf16` (input cast in, output cast
    /// back to f32; gradients reach the f32 weights through the casts).
    pub fn forward_mixed(&self, x: &Tensor, bf16: bool) -> Tensor {
        if bf16 {
            self.forward(&x.to_kind(Kind::BFloat16))
                .to_kind(Kind::Float)
        } else {
            self.forward(x)
        }
    }

    /// Freezes the weight and bias and adds a rank-`rank` adapter scaled by `alpha / rank`
    /// (parameters `<name>.lora_a`, `<name>.lora_b`). Returns false (and changes nothing) when the
    /// layer already has one.
    pub fn add_lora(&mut self, ps: &mut ParamStore, rank: i64, alpha: f64) -> bool {
        if self.lora.is_some() {
            return false;
        }
        let (out, input) = (self.output_dim(), self.input_dim());
        let bound = 1.0 / (input as f64).sqrt();
        let a = ps.uniform(format!("{}.lora_a", self.name), &[rank, input], bound);
        let b = ps.constant(format!("{}.lora_b", self.name), &[out, rank], 0.0);
        let _ = self.weight.set_requires_grad(false);
        if let Some(bias) = &self.bias {
            let _ = bias.set_requires_grad(false);
        }
        self.lora = Some(Lora {
            a,
            b,
            scale: alpha / rank as f64,
        });
        true
    }
}

/// LayerNorm over the last dimension with a learned gain and bias (init 1 and 0).
#[derive(Debug)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
}

impl LayerNorm {
    pub const EPS: f64 = 1e-5;

    pub fn new(ps: &mut ParamStore, name: &str, dim: i64) -> Self {
        Self {
            weight: ps.constant(format!("{name}.weight"), &[dim], 1.0),
            bias: ps.constant(format!("{name}.bias"), &[dim], 0.0),
        }
    }

    /// The gain and bias are applied outside libtorch's fused kernel: its backward sums their
    /// gradients in per-thread buffers, which makes training depend on the thread count; the
    /// autograd reductions of a plain multiply-add do not.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let d = self.weight.size()[0];
        // One fused multiply-add (`bias + ln * weight`) rather than a multiply, then an add.
        self.bias.addcmul(
            &x.layer_norm::<Tensor>([d], None, None, Self::EPS, false),
            &self.weight,
        )
    }
}

/// RMSNorm over the last dimension with a learned gain (init 1), applied to the input tokens.
#[derive(Debug)]
pub struct RmsNorm {
    weight: Tensor,
}

impl RmsNorm {
    pub const EPS: f64 = 1e-6;

    pub fn new(ps: &mut ParamStore, name: &str, dim: i64) -> Self {
        Self {
            weight: ps.constant(format!("{name}.weight"), &[dim], 1.0),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let d = self.weight.size()[0];
        // Gain outside the kernel, for the same reason as in `LayerNorm::forward`.
        x.rms_norm::<Tensor>([d], None, Self::EPS) * &self.weight
    }
}

/// Which linears of the encoder get LoRA adapters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoraTarget {
    /// The fused query/key/value projection.
    Qkv,
    /// The attention output projection (the paper's minimum).
    AttnOut,
    /// Both FFN linears.
    Ffn,
}

/// Multi-head self-attention. `mask` (`[B, L]` bool, true = the key may be attended to) drops
/// padded keys: their logits are `-inf`, so they get exactly zero weight.
#[derive(Debug)]
pub struct MultiHeadAttention {
    pub qkv: Linear,
    pub out: Linear,
    heads: i64,
    /// Use libtorch's `scaled_dot_product_attention` (one fused kernel) instead of the explicit
    /// `softmax(Q K^T / sqrt(d)) V`; same result up to rounding.
    pub fused: bool,
}

impl MultiHeadAttention {
    pub fn new(ps: &mut ParamStore, name: &str, d_model: i64, heads: i64, fused: bool) -> Self {
        Self {
            qkv: Linear::new(ps, &format!("{name}.qkv"), d_model, 3 * d_model, true),
            out: Linear::new(ps, &format!("{name}.out"), d_model, d_model, true),
            heads,
            fused,
        }
    }

    /// `x`: `[B, L, d]` normalized tokens. `queries`: `None` = every position queries (output
    /// `[B, L, d]`); `Some(q)` = only the first `q` positions do (output `[B, q, d]`), which is
    /// all the last layer needs when only `[cls]` is read out.
    /// `bf16`: the two projections multiply in bfloat16 ([`Linear::forward_mixed`]).
    pub fn forward(
        &self,
        x: &Tensor,
        mask: Option<&Tensor>,
        queries: Option<i64>,
        bf16: bool,
    ) -> Tensor {
        // Batch dims stay -1 in views: a traced (TorchScript) graph then takes any batch size.
        let (_, l, d) = x.size3().unwrap_or((0, 0, 0));
        let h = self.heads;
        let dh = d / h;
        // [B, L, 3d] -> [3, B, h, L, dh]
        let qkv = self
            .qkv
            .forward_mixed(x, bf16)
            .view([-1, l, 3, h, dh])
            .permute([2, 0, 3, 1, 4]);
        // `unbind`, not three `get`s: the backward of each `get` zero-fills a gradient of the
        // whole `qkv` and copies its slice in; `unbind`'s stacks the three once.
        let mut parts = qkv.unbind(0).into_iter();
        let (Some(mut q), Some(k), Some(v)) = (parts.next(), parts.next(), parts.next()) else {
            unreachable!("qkv has 3 parts along dim 0")
        };
        let lq = match queries {
            Some(n) => {
                q = q.narrow(2, 0, n);
                n
            }
            None => l,
        };
        // [B, 1, 1, L]: broadcast over heads and queries.
        let keep = mask.map(|m| m.view([-1, 1, 1, l]));
        let att = if self.fused {
            Tensor::scaled_dot_product_attention(&q, &k, &v, keep, 0.0, false, None, false)
        } else {
            let mut scores = q.matmul(&k.transpose(-2, -1)) * (1.0 / (dh as f64).sqrt());
            if let Some(keep) = &keep {
                scores = scores.masked_fill(&keep.logical_not(), f64::NEG_INFINITY);
            }
            scores.softmax(-1, Kind::Float).matmul(&v)
        };
        // [B, h, Lq, dh] -> [B, Lq, d]
        self.out
            .forward_mixed(&att.transpose(1, 2).reshape([-1, lq, d]), bf16)
    }
}

/// One pre-LN encoder layer: `x + MHA(LN(x))`, then `x + W2 GELU(W1 LN(x))`.
///
/// With `bf16` the four linears multiply in bfloat16 (AMX matmuls on recent Xeons); their
/// inputs and outputs, the attention kernel, GELU, the LayerNorms, the residual stream and the
/// parameters stay f32. (Running attention and GELU in bf16 too made the backward pass slower
/// on CPU.)
#[derive(Debug)]
pub struct EncoderLayer {
    pub ln1: LayerNorm,
    pub attn: MultiHeadAttention,
    pub ln2: LayerNorm,
    pub ffn1: Linear,
    pub ffn2: Linear,
    pub bf16: bool,
}

impl EncoderLayer {
    pub fn new(
        ps: &mut ParamStore,
        name: &str,
        d_model: i64,
        heads: i64,
        ffn_dim: i64,
        fused: bool,
    ) -> Self {
        Self {
            ln1: LayerNorm::new(ps, &format!("{name}.ln1"), d_model),
            attn: MultiHeadAttention::new(ps, &format!("{name}.attn"), d_model, heads, fused),
            ln2: LayerNorm::new(ps, &format!("{name}.ln2"), d_model),
            ffn1: Linear::new(ps, &format!("{name}.ffn1"), d_model, ffn_dim, true),
            ffn2: Linear::new(ps, &format!("{name}.ffn2"), ffn_dim, d_model, true),
            bf16: false,
        }
    }

    /// See [`MultiHeadAttention::forward`] for `queries`.
    pub fn forward(&self, x: &Tensor, mask: Option<&Tensor>, queries: Option<i64>) -> Tensor {
        let a = self
            .attn
            .forward(&self.ln1.forward(x), mask, queries, self.bf16);
        let x = match queries {
            Some(n) => x.narrow(1, 0, n) + a,
            None => x + a,
        };
        let h = self.ffn1.forward_mixed(&self.ln2.forward(&x), self.bf16);
        x + self.ffn2.forward_mixed(&h.gelu("none"), self.bf16)
    }

    fn linears_mut(&mut self, target: LoraTarget) -> Vec<&mut Linear> {
        match target {
            LoraTarget::Qkv => vec![&mut self.attn.qkv],
            LoraTarget::AttnOut => vec![&mut self.attn.out],
            LoraTarget::Ffn => vec![&mut self.ffn1, &mut self.ffn2],
        }
    }
}

/// A stack of pre-LN layers and the final LayerNorm.
#[derive(Debug)]
pub struct Encoder {
    pub layers: Vec<EncoderLayer>,
    pub ln_final: LayerNorm,
}

impl Encoder {
    pub fn new(
        ps: &mut ParamStore,
        name: &str,
        d_model: i64,
        heads: i64,
        num_layers: usize,
        ffn_dim: i64,
        fused: bool,
    ) -> Self {
        let layers = (0..num_layers)
            .map(|i| {
                EncoderLayer::new(
                    ps,
                    &format!("{name}.layers.{i}"),
                    d_model,
                    heads,
                    ffn_dim,
                    fused,
                )
            })
            .collect();
        Self {
            layers,
            ln_final: LayerNorm::new(ps, &format!("{name}.ln_final"), d_model),
        }
    }

    /// Runs the attention and FFN blocks of every layer in bfloat16 (see [`EncoderLayer`]).
    pub fn set_bf16(&mut self, on: bool) {
        for layer in &mut self.layers {
            layer.bf16 = on;
        }
    }

    /// Every token's output `[B, L, d]`.
    pub fn forward(&self, x: &Tensor, mask: Option<&Tensor>) -> Tensor {
        let mut h = x.shallow_clone();
        for layer in &self.layers {
            h = layer.forward(&h, mask, None);
        }
        self.ln_final.forward(&h)
    }

    /// The output of the first token only, `[B, d]`. Identical to `forward(x, mask)[:, 0]`, but
    /// the last layer computes queries, residuals and the FFN for that one token only (the
    /// other tokens still provide keys and values), which saves most of its cost.
    pub fn forward_first(&self, x: &Tensor, mask: Option<&Tensor>) -> Tensor {
        let n = self.layers.len();
        let mut h = x.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let q = (i + 1 == n).then_some(1);
            h = layer.forward(&h, mask, q);
        }
        if n == 0 {
            h = h.narrow(1, 0, 1);
        }
        self.ln_final.forward(&h.squeeze_dim(1))
    }

    /// Adds LoRA adapters to the `targets` of every layer; returns how many were added.
    pub fn add_lora(
        &mut self,
        ps: &mut ParamStore,
        rank: i64,
        alpha: f64,
        targets: &[LoraTarget],
    ) -> usize {
        let mut added = 0;
        for layer in &mut self.layers {
            for &t in targets {
                for lin in layer.linears_mut(t) {
                    added += usize::from(lin.add_lora(ps, rank, alpha));
                }
            }
        }
        added
    }
}
