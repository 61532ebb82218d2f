//! Token embeddings of the MMTransformer: how one flat input stream (the observation or the
//! reference observation, `[B, W]`) becomes a sequence of `d_model` tokens.
//!
//! The stream is first cut into consecutive *terms* (`term_dims`, e.g. joint positions, joint
//! velocities, base angular velocity, ...). Then:
//! - **V1, `linear`**: every term goes through its own linear layer to `tokens_per_term` tokens
//!   (a `len -> k * d_model` projection reshaped to `k x d_model`). With no `term_dims` this is
//!   the paper's V1: the whole vector projected and reshaped to `seq_len x d_model`.
//! - **V2, `grouped`**: one token per *group* of terms. A group concatenates its terms (a term may
//!   belong to several groups, so related quantities can share dimensions), then mixes them with
//!   a SwiGLU projection `W_o (silu(W_g x) * (W_u x))` to `d_model`. Terms that carry a history
//!   (`term_history[i] = H > 1`, the term laid out as `H` consecutive frames of `F` features) first
//!   go through a 1-D convolution over time (`F -> F` channels, odd kernel, same length) and GELU.

use tch::Tensor;

use super::transformer::{Linear, ParamStore};
use crate::{Result, RlError};

/// V1 or V2 (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmbeddingKind {
    /// V1: one linear projection per term.
    Linear,
    /// V2: one SwiGLU-mixed token per group of terms, history terms through a 1-D convolution.
    Grouped,
}

/// How one input stream is tokenized.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TokenizerConfig {
    /// Default [`EmbeddingKind::Linear`].
    pub embedding: EmbeddingKind,
    /// Widths of the consecutive terms of the stream; they must add up to its width. Default
    /// empty: one term spanning the whole stream.
    pub term_dims: Vec<usize>,
    /// V1: tokens each term is projected to. Default 1.
    pub tokens_per_term: usize,
    /// V2: the groups, each a list of term indices (0-based). Default empty: one group per term.
    pub groups: Vec<Vec<usize>>,
    /// V2: history length of each term (1: no history). Default empty: no term has a history.
    pub term_history: Vec<usize>,
    /// V2: kernel size of the temporal convolution (odd). Default 3.
    pub conv_kernel: usize,
}

impl Default for TokenizerConfig {
    fn default() -> Self {
        Self {
            embedding: EmbeddingKind::Linear,
            term_dims: Vec::new(),
            tokens_per_term: 1,
            groups: Vec::new(),
            term_history: Vec::new(),
            conv_kernel: 3,
        }
    }
}

impl TokenizerConfig {
    /// V1 with one token per term.
    pub fn per_term(term_dims: Vec<usize>) -> Self {
        Self {
            term_dims,
            ..Default::default()
        }
    }

    /// V2 with the given groups of terms.
    pub fn grouped(term_dims: Vec<usize>, groups: Vec<Vec<usize>>) -> Self {
        Self {
            embedding: EmbeddingKind::Grouped,
            term_dims,
            groups,
            ..Default::default()
        }
    }
}

/// The temporal convolution of one history term.
#[derive(Debug)]
struct TermConv {
    weight: Tensor,
    bias: Tensor,
    history: i64,
    features: i64,
}

#[derive(Debug)]
struct Group {
    terms: Vec<usize>,
    gate: Linear,
    up: Linear,
    out: Linear,
}

#[derive(Debug)]
enum Inner {
    Linear {
        projections: Vec<Linear>,
        tokens_per_term: i64,
    },
    Grouped {
        convs: Vec<Option<TermConv>>,
        groups: Vec<Group>,
    },
}

/// A built tokenizer: `forward([B, W]) -> [B, T, d_model]`.
#[derive(Debug)]
pub struct TokenEmbedding {
    /// `(start, width)` of each term.
    terms: Vec<(i64, i64)>,
    inner: Inner,
    d_model: i64,
    num_tokens: i64,
}

impl TokenEmbedding {
    /// Builds the embedding of a stream of `width` features; `field` names the config entry in
    /// errors.
    pub fn new(
        ps: &mut ParamStore,
        name: &str,
        field: &str,
        width: usize,
        config: &TokenizerConfig,
        d_model: i64,
    ) -> Result<Self> {
        let err = |sub: &str, msg: String| RlError::config(&format!("{field}.{sub}"), msg);
        if width == 0 {
            return Err(err("term_dims", "the stream has width 0".into()));
        }
        let dims: Vec<usize> = if config.term_dims.is_empty() {
            vec![width]
        } else {
            config.term_dims.clone()
        };
        if dims.contains(&0) {
            return Err(err("term_dims", "a term has width 0".into()));
        }
        let total: usize = dims.iter().sum();
        if total != width {
            return Err(err(
                "term_dims",
                format!("terms add up to {total}, the stream has width {width}"),
            ));
        }
        let mut terms = Vec::with_capacity(dims.len());
        let mut start = 0i64;
        for &d in &dims {
            terms.push((start, d as i64));
            start += d as i64;
        }
        let (inner, num_tokens) = match config.embedding {
            EmbeddingKind::Linear => {
                if config.tokens_per_term == 0 {
                    return Err(err("tokens_per_term", "must be at least 1".into()));
                }
                if !config.groups.is_empty() || !config.term_history.is_empty() {
                    return Err(err(
                        "embedding",
                        "`groups` and `term_history` need `embedding = \"grouped\"`".into(),
                    ));
                }
                let k = config.tokens_per_term as i64;
                let projections = terms
                    .iter()
                    .enumerate()
                    .map(|(i, &(_, w))| {
                        Linear::new(ps, &format!("{name}.term.{i}"), w, k * d_model, true)
                    })
                    .collect::<Vec<_>>();
                let n = k * terms.len() as i64;
                (
                    Inner::Linear {
                        projections,
                        tokens_per_term: k,
                    },
                    n,
                )
            }
            EmbeddingKind::Grouped => {
                let history: Vec<usize> = if config.term_history.is_empty() {
                    vec![1; terms.len()]
                } else {
                    config.term_history.clone()
                };
                if history.len() != terms.len() {
                    return Err(err(
                        "term_history",
                        format!("{} entries for {} terms", history.len(), terms.len()),
                    ));
                }
                let kernel = config.conv_kernel as i64;
                let mut convs = Vec::with_capacity(terms.len());
                for (i, (&h, &(_, w))) in history.iter().zip(&terms).enumerate() {
                    let h = h as i64;
                    if h == 0 || w % h != 0 {
                        return Err(err(
                            "term_history",
                            format!("term {i} of width {w} cannot hold {h} frames"),
                        ));
                    }
                    if h == 1 {
                        convs.push(None);
                        continue;
                    }
                    if kernel % 2 == 0 {
                        return Err(err("conv_kernel", format!("{kernel} is not odd")));
                    }
                    let f = w / h;
                    let bound = 1.0 / ((f * kernel) as f64).sqrt();
                    convs.push(Some(TermConv {
                        weight: ps.uniform(
                            format!("{name}.conv.{i}.weight"),
                            &[f, f, kernel],
                            bound,
                        ),
                        bias: ps.uniform(format!("{name}.conv.{i}.bias"), &[f], bound),
                        history: h,
                        features: f,
                    }));
                }
                let group_terms: Vec<Vec<usize>> = if config.groups.is_empty() {
                    (0..terms.len()).map(|i| vec![i]).collect()
                } else {
                    config.groups.clone()
                };
                let mut groups = Vec::with_capacity(group_terms.len());
                for (g, members) in group_terms.into_iter().enumerate() {
                    if members.is_empty() {
                        return Err(err("groups", format!("group {g} is empty")));
                    }
                    let mut w = 0;
                    for &t in &members {
                        let (_, tw) = terms.get(t).ok_or_else(|| {
                            err(
                                "groups",
                                format!("group {g} names term {t}, there are {}", terms.len()),
                            )
                        })?;
                        w += tw;
                    }
                    let p = format!("{name}.group.{g}");
                    groups.push(Group {
                        terms: members,
                        gate: Linear::new(ps, &format!("{p}.gate"), w, d_model, true),
                        up: Linear::new(ps, &format!("{p}.up"), w, d_model, true),
                        out: Linear::new(ps, &format!("{p}.out"), d_model, d_model, true),
                    });
                }
                let n = groups.len() as i64;
                (Inner::Grouped { convs, groups }, n)
            }
        };
        Ok(Self {
            terms,
            inner,
            d_model,
            num_tokens,
        })
    }

    /// Tokens produced per sample.
    pub fn num_tokens(&self) -> i64 {
        self.num_tokens
    }

    /// `[B, W] -> [B, T, d_model]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let term = |i: usize| {
            let (s, w) = self.terms[i];
            x.narrow(1, s, w)
        };
        match &self.inner {
            Inner::Linear {
                projections,
                tokens_per_term,
            } => {
                let toks: Vec<Tensor> = projections
                    .iter()
                    .enumerate()
                    .map(|(i, p)| {
                        p.forward(&term(i))
                            .view([-1, *tokens_per_term, self.d_model])
                    })
                    .collect();
                if toks.len() == 1 {
                    toks.into_iter().next().unwrap_or_default()
                } else {
                    Tensor::cat(&toks, 1)
                }
            }
            Inner::Grouped { convs, groups } => {
                let feats: Vec<Tensor> = convs
                    .iter()
                    .enumerate()
                    .map(|(i, c)| match c {
                        None => term(i),
                        Some(c) => {
                            // [B, H*F] (frames consecutive) -> [B, F, H]: channels = features.
                            let seq = term(i).view([-1, c.history, c.features]).transpose(1, 2);
                            let k = c.weight.size()[2];
                            seq.conv1d(&c.weight, Some(&c.bias), [1], [k / 2], [1], 1)
                                .gelu("none")
                                .transpose(1, 2)
                                .reshape([-1, c.history * c.features])
                        }
                    })
                    .collect();
                let toks: Vec<Tensor> = groups
                    .iter()
                    .map(|g| {
                        let parts: Vec<&Tensor> = g.terms.iter().map(|&t| &feats[t]).collect();
                        let xin = if parts.len() == 1 {
                            parts[0].shallow_clone()
                        } else {
                            Tensor::cat(&parts, 1)
                        };
                        g.out
                            .forward(&(g.gate.forward(&xin).silu() * g.up.forward(&xin)))
                            .unsqueeze(1)
                    })
                    .collect();
                Tensor::cat(&toks, 1)
            }
        }
    }
}
