//! The IK network `f`: human body pose (22 joints, axis-angle) -> robot joint positions.
//!
//! A small ViT-like Transformer encoder: each joint's features (its position, or the paper's
//! rotation vector) are one token, or each limb's joints together one patch token (a linear
//! embedding, shared or per token) plus a learned positional embedding, pre-LayerNorm encoder
//! blocks (multi-head self-attention + GELU feed-forward), then mean pooling over tokens or the
//! flattened tokens, and a linear head. Optional
//! spectral normalisation (one power iteration per forward, as in Miyato et al.) bounds each
//! linear map's gain, which helps the smoothness term.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::human::fk_tch::forward_kinematics;
use crate::human::skeleton::NUM_BODY_JOINTS;

/// Architecture of the IK network.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    pub d_model: i64,
    pub layers: i64,
    pub heads: i64,
    /// Feed-forward width as a multiple of `d_model`.
    pub ffn_ratio: i64,
    pub spectral_norm: bool,
    /// Token embedding: `shared` (one linear map for every joint, ViT-style) or `per_joint`
    /// (each joint its own 3 -> d_model map).
    pub embedding: Embedding,
    /// Readout: `mean` pooling over tokens, or `flatten` (the head reads every token).
    pub pooling: Pooling,
    /// What each joint's token carries (default: its position). `IkModel::load` reads a
    /// checkpoint from before the option as the paper's rotation vector.
    pub tokens: Tokens,
    /// Which joints share a token: `limb` (one token per limb, the default) or `joint`.
    /// `IkModel::load` reads a checkpoint from before the option as `joint`.
    pub patches: Patches,
}

/// How the joints' features are cut into tokens, as ViT cuts an image into patches.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Patches {
    /// One token per body joint: 22 tokens (the paper).
    Joint,
    /// One token per limb (the default): each leg (hip, knee, ankle, foot), the spine with
    /// the neck and head, each arm with its collar (collar, shoulder, elbow, wrist). The
    /// pelvis is left out: its position is the origin and its rotation the canonical root,
    /// the same in every pose. 5 tokens instead of 22: 3.6-5.5x the frames per second on a
    /// Zen 1 EPYC, each training step 2.4x cheaper; at twice the steps the fit is as good
    /// (H1-2) or better (G1) than with a token per joint (docs/experiments.md).
    #[default]
    Limb,
}

impl Patches {
    /// The body joints of each token, in order.
    pub fn groups(self) -> Vec<Vec<usize>> {
        use crate::human::skeleton::joint::*;
        match self {
            Patches::Joint => (0..NUM_BODY_JOINTS).map(|j| vec![j]).collect(),
            Patches::Limb => vec![
                vec![L_HIP, L_KNEE, L_ANKLE, L_FOOT],
                vec![R_HIP, R_KNEE, R_ANKLE, R_FOOT],
                vec![SPINE1, SPINE2, SPINE3, NECK, HEAD],
                vec![L_COLLAR, L_SHOULDER, L_ELBOW, L_WRIST],
                vec![R_COLLAR, R_SHOULDER, R_ELBOW, R_WRIST],
            ],
        }
    }

    /// Joint slots per token: the largest group (smaller groups leave their last slots zero).
    pub fn slots(self) -> usize {
        self.groups().iter().map(Vec::len).max().unwrap_or(1)
    }
}

/// The features of a joint's token.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Tokens {
    /// The joint's local rotation vector (the paper).
    #[default]
    Rotation,
    /// The rotation vector and the joint's position relative to the pelvis on the calibrated
    /// skeleton (robot scale), by human FK inside the network: the `L_dist` targets themselves.
    RotationPosition,
    /// The position alone (the default): the network sees where the joints are, not how the
    /// mocap's skeleton distributes the rotations that put them there. Real mocap bends its
    /// spine segments against each other by 0.3-0.5 rad and puts 30 degrees of the upper
    /// arm's twist into the elbow, where the library and the random poses do neither; on the
    /// CMU clip this token halves the wrists' error (docs/experiments.md).
    Position,
}

impl Tokens {
    pub fn has_rotation(self) -> bool {
        self != Tokens::Position
    }
    pub fn has_position(self) -> bool {
        self != Tokens::Rotation
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Embedding {
    Shared,
    PerJoint,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Pooling {
    Mean,
    Flatten,
}

impl Default for NetworkConfig {
    /// d_model 56, 2 layers, 4 heads, FFN 2x, a per-token embedding of limb patches and a
    /// flattened readout: 65 k parameters (90 k with a token per joint). Measured with a
    /// token per joint on the held-out library clips after 3,000 steps (docs/experiments.md),
    /// the flattened readout is what generalises: 0.043 m mean error, 0.049 at d_model 64 /
    /// FFN 3x (127 k), 0.084 with the paper's mean pooling.
    fn default() -> Self {
        Self {
            d_model: 56,
            layers: 2,
            heads: 4,
            ffn_ratio: 2,
            spectral_norm: false,
            embedding: Embedding::PerJoint,
            pooling: Pooling::Flatten,
            tokens: Tokens::Position,
            patches: Patches::Limb,
        }
    }
}

impl NetworkConfig {
    /// Features per joint: 3 per rotation vector or position.
    pub fn joint_features(&self) -> i64 {
        3 * (self.tokens.has_rotation() as i64 + self.tokens.has_position() as i64)
    }

    /// Features per token: a joint's for each of the patch's slots.
    pub fn token_features(&self) -> i64 {
        self.joint_features() * self.patches.slots() as i64
    }

    /// Tokens per pose.
    pub fn num_tokens(&self) -> i64 {
        self.patches.groups().len() as i64
    }
}

/// A linear layer, optionally spectrally normalised.
#[derive(Debug)]
struct Linear {
    ws: Tensor,
    bs: Tensor,
    /// Power-iteration vector (not trained).
    u: Option<Tensor>,
}

impl Linear {
    fn new(p: nn::Path, i: i64, o: i64, sn: bool) -> Self {
        let lin = nn::linear(&p, i, o, Default::default());
        let u = sn.then(|| {
            p.var("sn_u", &[o], nn::Init::Const(1.0 / (o as f64).sqrt()))
                .set_requires_grad(false)
        });
        Linear {
            ws: lin.ws,
            bs: lin
                .bs
                .unwrap_or_else(|| Tensor::zeros([o], (Kind::Float, p.device()))),
            u,
        }
    }

    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        x.linear(&self.weight(train), Some(&self.bs))
    }

    /// The weight the forward pass multiplies by: `ws`, or `ws / sigma` with spectral
    /// normalisation (`train` advances the power iteration).
    fn weight(&self, train: bool) -> Tensor {
        match &self.u {
            None => self.ws.shallow_clone(),
            Some(u) => {
                let (u_new, v) = tch::no_grad(|| {
                    let v = self.ws.transpose(0, 1).mv(u);
                    let v = &v / (v.norm() + 1e-12);
                    let un = self.ws.mv(&v);
                    let un = &un / (un.norm() + 1e-12);
                    (un, v)
                });
                if train {
                    tch::no_grad(|| {
                        let mut u = u.shallow_clone();
                        u.copy_(&u_new)
                    });
                }
                let sigma = u_new.dot(&self.ws.mv(&v));
                &self.ws / sigma.clamp_min(1e-6)
            }
        }
    }

    fn export(&self) -> LinearWeights {
        tch::no_grad(|| {
            let w = self.weight(false); // [out, in]
            let (out, inp) = w.size2().unwrap_or((0, 0));
            LinearWeights {
                inp: inp as usize,
                out: out as usize,
                w_t: to_vec(&w.transpose(0, 1)),
                b: to_vec(&self.bs),
            }
        })
    }
}

/// `t`'s values as f32, flattened row-major.
pub(crate) fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().to_kind(Kind::Float).contiguous().flatten(0, -1))
        .unwrap_or_default()
}

fn export_ln(ln: &nn::LayerNorm, d: i64) -> LayerNormWeights {
    let ones = || Tensor::ones([d], (Kind::Float, tch::Device::Cpu));
    let zeros = || Tensor::zeros([d], (Kind::Float, tch::Device::Cpu));
    LayerNormWeights {
        w: to_vec(&ln.ws.as_ref().map_or_else(ones, |t| t.shallow_clone())),
        b: to_vec(&ln.bs.as_ref().map_or_else(zeros, |t| t.shallow_clone())),
    }
}

/// A linear map's weights for [`crate::ik::inference`]: `w_t` is `[inp, out]` row-major (the
/// transpose of tch's `[out, inp]`), spectral normalisation already applied.
#[derive(Clone, Debug)]
pub(crate) struct LinearWeights {
    pub inp: usize,
    pub out: usize,
    pub w_t: Vec<f32>,
    pub b: Vec<f32>,
}

/// A LayerNorm's affine parameters (eps is tch's default, [`LAYER_NORM_EPS`]).
#[derive(Clone, Debug)]
pub(crate) struct LayerNormWeights {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

/// The eps of every LayerNorm here (they are built with tch's default config).
pub(crate) const LAYER_NORM_EPS: f32 = 1e-5;

#[derive(Clone, Debug)]
pub(crate) struct BlockWeights {
    pub ln1: LayerNormWeights,
    pub qkv: LinearWeights,
    pub out: LinearWeights,
    pub ln2: LayerNormWeights,
    pub ff1: LinearWeights,
    pub ff2: LinearWeights,
}

/// Every weight of an [`IkNetwork`] as plain f32 arrays, as the eval-mode forward uses them.
#[derive(Clone, Debug)]
pub(crate) struct NetworkWeights {
    pub d_model: usize,
    pub heads: usize,
    pub num_dofs: usize,
    pub pooling: Pooling,
    /// Features per token: `joint_features` per slot of a patch.
    pub token_features: usize,
    /// Features per joint (3, or 6 with both rotation and position).
    pub joint_features: usize,
    /// The body joints of each token ([`Patches::groups`]); a token's slots past its group
    /// are zero.
    pub groups: Vec<Vec<usize>>,
    /// Rest offsets `[22, 3]` of the skeleton whose joint positions the tokens carry.
    pub fk_offsets: Option<Vec<f32>>,
    pub tokens: Tokens,
    /// Per-token embedding `[T, F, d]`, or `None` for the shared `embed`.
    pub joint_embed: Option<Vec<f32>>,
    pub embed: LinearWeights,
    /// `[T, d]`.
    pub pos: Vec<f32>,
    pub blocks: Vec<BlockWeights>,
    pub ln: LayerNormWeights,
    pub head: LinearWeights,
}

#[derive(Debug)]
struct Block {
    ln1: nn::LayerNorm,
    qkv: Linear,
    out: Linear,
    ln2: nn::LayerNorm,
    ff1: Linear,
    ff2: Linear,
    heads: i64,
}

impl Block {
    fn new(p: nn::Path, cfg: &NetworkConfig) -> Self {
        let d = cfg.d_model;
        let sn = cfg.spectral_norm;
        Block {
            ln1: nn::layer_norm(&p / "ln1", vec![d], Default::default()),
            qkv: Linear::new(&p / "qkv", d, 3 * d, sn),
            out: Linear::new(&p / "out", d, d, sn),
            ln2: nn::layer_norm(&p / "ln2", vec![d], Default::default()),
            ff1: Linear::new(&p / "ff1", d, cfg.ffn_ratio * d, sn),
            ff2: Linear::new(&p / "ff2", cfg.ffn_ratio * d, d, sn),
            heads: cfg.heads,
        }
    }

    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let (b, t, d) = x.size3().unwrap_or((0, 0, 0));
        let dh = d / self.heads;
        let qkv = self.qkv.forward(&self.ln1.forward(x), train); // [B, T, 3D]
        let qkv = qkv.view([b, t, 3, self.heads, dh]).permute([2, 0, 3, 1, 4]); // [3, B, H, T, dh]
        let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2));
        // The fused kernel: the batched 22 x 22 products of the plain formula are small GEMMs
        // that cost more in dispatch than in arithmetic.
        let y = Tensor::scaled_dot_product_attention(
            &q,
            &k,
            &v,
            None::<Tensor>,
            0.0,
            false,
            None,
            false,
        )
        .transpose(1, 2)
        .reshape([b, t, d]);
        let x = x + self.out.forward(&y, train);
        let h = self.ff1.forward(&self.ln2.forward(&x), train).gelu("none");
        &x + self.ff2.forward(&h, train)
    }
}

/// The IK network. Variables live in the [`nn::VarStore`] it was built on.
#[derive(Debug)]
pub struct IkNetwork {
    embed: Linear,
    /// `[T, F, d]` per-token embedding (replaces `embed` when set).
    joint_embed: Option<Tensor>,
    /// With patches other than one per joint: for each token slot, the joint it reads
    /// (`[T * slots]`; 22, a row of zeros, for an empty slot).
    patch_index: Option<Tensor>,
    patches: Patches,
    /// Body rest offsets `[22, 3]` (calibrated, times alpha; not trained) when the tokens carry
    /// joint positions.
    fk_offsets: Option<Tensor>,
    tokens: Tokens,
    pos: Tensor,
    pooling: Pooling,
    blocks: Vec<Block>,
    ln: nn::LayerNorm,
    head: Linear,
    pub num_dofs: i64,
}

impl IkNetwork {
    pub fn new(p: &nn::Path, cfg: &NetworkConfig, num_dofs: usize) -> Self {
        let d = cfg.d_model;
        let sn = cfg.spectral_norm;
        let f = cfg.token_features();
        let nt = cfg.num_tokens();
        let blocks = (0..cfg.layers)
            .map(|i| Block::new(p / format!("block{i}"), cfg))
            .collect();
        IkNetwork {
            embed: Linear::new(p / "embed", f, d, false),
            joint_embed: (cfg.embedding == Embedding::PerJoint).then(|| {
                p.var(
                    "joint_embed",
                    &[nt, f, d],
                    nn::Init::Randn {
                        mean: 0.0,
                        stdev: 1.0 / (f as f64).sqrt(),
                    },
                )
            }),
            fk_offsets: cfg.tokens.has_position().then(|| {
                p.var(
                    "fk_offsets",
                    &[NUM_BODY_JOINTS as i64, 3],
                    nn::Init::Const(0.0),
                )
                .set_requires_grad(false)
            }),
            patch_index: (cfg.patches != Patches::Joint).then(|| {
                let slots = cfg.patches.slots();
                let idx: Vec<i64> = cfg
                    .patches
                    .groups()
                    .iter()
                    .flat_map(|g| (0..slots).map(|s| g.get(s).map_or(NUM_BODY_JOINTS, |&j| j)))
                    .map(|j| j as i64)
                    .collect();
                Tensor::from_slice(&idx).to_device(p.device())
            }),
            patches: cfg.patches,
            tokens: cfg.tokens,
            pooling: cfg.pooling,
            pos: p.var(
                "pos",
                &[nt, d],
                nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            ),
            blocks,
            ln: nn::layer_norm(p / "ln", vec![d], Default::default()),
            head: Linear::new(
                p / "head",
                match cfg.pooling {
                    Pooling::Mean => d,
                    Pooling::Flatten => d * nt,
                },
                num_dofs as i64,
                sn,
            ),
            num_dofs: num_dofs as i64,
        }
    }

    /// Sets the skeleton of the position features: `offsets` `[>= 22, 3]` rest offsets of the
    /// calibrated skeleton (body joints first), already scaled to robot space. No-op without
    /// `tokens` without positions.
    pub fn set_fk_offsets(&self, offsets: &Tensor) {
        if let Some(o) = &self.fk_offsets {
            tch::no_grad(|| {
                let mut o = o.shallow_clone();
                o.copy_(
                    &offsets
                        .narrow(0, 0, NUM_BODY_JOINTS as i64)
                        .to_kind(Kind::Float)
                        .to_device(o.device()),
                )
            });
        }
    }

    /// The tokens' features `[B, T, F]`: the pose and/or the joint positions, per joint or
    /// gathered into patches.
    fn token_input(&self, pose: &Tensor) -> Tensor {
        let x = self.joint_input(pose);
        match &self.patch_index {
            None => x,
            Some(idx) => {
                let (b, _, f) = x.size3().unwrap_or((0, 0, 0));
                let zero = Tensor::zeros([b, 1, f], (x.kind(), x.device()));
                Tensor::cat(&[x, zero], 1)
                    .index_select(1, idx)
                    .view([b, self.pos.size()[0], -1])
            }
        }
    }

    /// Each joint's features `[B, 22, F]`: the pose and/or the joint positions.
    fn joint_input(&self, pose: &Tensor) -> Tensor {
        match &self.fk_offsets {
            None => pose.shallow_clone(),
            // Constant inputs to the network: no gradient flows into the pose.
            Some(off) => {
                let pos = if pose.device() == tch::Device::Cpu && pose.size()[0] <= 64 {
                    // A few poses (streaming): 22 small libtorch ops per joint chain would
                    // triple the latency; the inference path's scalar FK takes microseconds.
                    let p = Vec::<f32>::try_from(pose.to_kind(Kind::Float).reshape([-1]))
                        .unwrap_or_default();
                    let o = Vec::<f32>::try_from(off.reshape([-1])).unwrap_or_default();
                    let v: Vec<f32> = p
                        .chunks_exact(3 * NUM_BODY_JOINTS)
                        .flat_map(|x| super::inference::body_positions(x, &o))
                        .flatten()
                        .collect();
                    Tensor::from_slice(&v).view([-1, NUM_BODY_JOINTS as i64, 3])
                } else {
                    tch::no_grad(|| body_positions(&pose.detach(), off))
                };
                match self.tokens {
                    Tokens::Position => pos,
                    _ => Tensor::cat(&[pose, &pos], -1),
                }
            }
        }
    }

    /// `[B, 22, 3]` body pose -> `[B, dof]` joint positions. `train` updates the spectral-norm
    /// power iteration (no other train/eval difference: no dropout).
    pub fn forward_t(&self, pose: &Tensor, train: bool) -> Tensor {
        let pose = &self.token_input(pose);
        let e = match &self.joint_embed {
            // One [B, 3] x [3, d] product per joint, batched over the joints. Made contiguous
            // once here: element-wise ops keep their input's layout, so the joint-major layout
            // would otherwise reach every later layer and cost a copy in each.
            Some(w) => pose.transpose(0, 1).bmm(w).transpose(0, 1).contiguous(),
            None => self.embed.forward(pose, train),
        };
        let mut x = e + &self.pos;
        for b in &self.blocks {
            x = b.forward(&x, train);
        }
        let x = self.ln.forward(&x);
        let pooled = match self.pooling {
            Pooling::Mean => x.mean_dim(1, false, x.kind()),
            Pooling::Flatten => x.flatten(1, -1),
        };
        self.head.forward(&pooled, train)
    }

    pub fn forward(&self, pose: &Tensor) -> Tensor {
        self.forward_t(pose, false)
    }

    /// The weights as the eval-mode forward uses them, copied out for the CPU inference path.
    pub(crate) fn export(&self) -> NetworkWeights {
        let d = self.pos.size()[1];
        let token_features = self.embed.ws.size()[1] as usize;
        let slots = self.patches.slots();
        NetworkWeights {
            d_model: d as usize,
            heads: self.blocks.first().map_or(1, |b| b.heads as usize),
            num_dofs: self.num_dofs as usize,
            pooling: self.pooling,
            token_features,
            joint_features: token_features / slots,
            groups: self.patches.groups(),
            fk_offsets: self.fk_offsets.as_ref().map(to_vec),
            tokens: self.tokens,
            joint_embed: self.joint_embed.as_ref().map(to_vec),
            embed: self.embed.export(),
            pos: to_vec(&self.pos),
            blocks: self
                .blocks
                .iter()
                .map(|b| BlockWeights {
                    ln1: export_ln(&b.ln1, d),
                    qkv: b.qkv.export(),
                    out: b.out.export(),
                    ln2: export_ln(&b.ln2, d),
                    ff1: b.ff1.export(),
                    ff2: b.ff2.export(),
                })
                .collect(),
            ln: export_ln(&self.ln, d),
            head: self.head.export(),
        }
    }
}

/// Positions `[B, 22, 3]` of the body joints relative to the pelvis for poses `[B, 22, 3]`
/// (joint 0 the root orientation) on rest offsets `[22, 3]`: human FK with the root at zero.
pub fn body_positions(pose: &Tensor, offsets: &Tensor) -> Tensor {
    let root = Tensor::zeros([pose.size()[0], 3], (offsets.kind(), offsets.device()));
    forward_kinematics(&pose.to_kind(offsets.kind()), &root, offsets)
}

/// Number of trainable parameters in a var store.
pub fn num_parameters(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each patching reads every body joint but the constant pelvis once, whatever its slots.
    #[test]
    fn patches_cover_the_body_once() {
        for (p, tokens, slots) in [(Patches::Joint, 22, 1), (Patches::Limb, 5, 5)] {
            let groups = p.groups();
            assert_eq!((groups.len(), p.slots()), (tokens, slots), "{p:?}");
            let mut seen: Vec<usize> = groups.concat();
            seen.sort_unstable();
            let first = if p == Patches::Joint { 0 } else { 1 };
            assert_eq!(seen, (first..NUM_BODY_JOINTS).collect::<Vec<_>>(), "{p:?}");
        }
        let limb = NetworkConfig::default();
        assert_eq!(limb.patches, Patches::Limb);
        assert_eq!((limb.num_tokens(), limb.token_features()), (5, 15));
        let joint = NetworkConfig {
            patches: Patches::Joint,
            ..limb
        };
        assert_eq!((joint.num_tokens(), joint.token_features()), (22, 3));
    }
}
