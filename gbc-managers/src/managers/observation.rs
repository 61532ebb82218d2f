//! ObservationManager: groups of terms concatenated into one contiguous `[N, D]` buffer each.
//!
//! Per term, in this order (Isaac Lab's): compute -> additive noise -> clip -> scale -> history.
//! With `history_length = H > 1` the term keeps a ring buffer of its last `H` processed values
//! and contributes `H * dim` columns, oldest first. After a reset the env's history is filled
//! with its first new observation. Noise is drawn from one seeded stream per env and group.

use gbc_core::Result;

use crate::config::{NoiseCfg, ObsGroupCfg};
use crate::registry::Registry;
use crate::rng::EnvRngs;
use crate::term::{BuildCtx, ObservationTerm, TermCtx};

struct Slot {
    name: String,
    term: Box<dyn ObservationTerm>,
    dim: usize,
    noise: Option<NoiseCfg>,
    clip: Option<[f32; 2]>,
    scale: f32,
    history: usize,
    /// `[N, dim]` this step's processed value.
    value: Vec<f32>,
    /// `[N, H, dim]` ring buffer; slot `head` holds the newest value.
    ring: Vec<f32>,
    head: usize,
    /// `[N]` the env's ring must be filled with its next value (after a reset).
    fill: Vec<bool>,
}

/// One group: its terms and its `[N, D]` buffer.
pub struct ObsGroup {
    pub name: String,
    slots: Vec<Slot>,
    dim: usize,
    enable_noise: bool,
    rngs: EnvRngs,
    buf: Vec<f32>,
}

impl ObsGroup {
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// `[N, D]` row-major.
    pub fn buffer(&self) -> &[f32] {
        &self.buf
    }

    /// The group's mirror map (`None` when a term has none): each term's map, repeated over
    /// its history blocks.
    pub fn mirror_map(&self, m: &crate::term::Mirror) -> Option<gbc_core::vec_env::MirrorMap> {
        let mut map = gbc_core::vec_env::MirrorMap {
            src: Vec::with_capacity(self.dim),
            sign: Vec::with_capacity(self.dim),
        };
        let mut off = 0;
        for s in &self.slots {
            let t = s.term.mirror(m)?;
            if t.len() != s.dim {
                return None;
            }
            for h in 0..s.history {
                for &(c, sign) in &t {
                    map.src.push(off + h * s.dim + c);
                    map.sign.push(sign);
                }
            }
            off += s.dim * s.history;
        }
        Some(map)
    }

    /// `(name, columns)` of each term in the group, in buffer order.
    pub fn layout(&self) -> impl Iterator<Item = (&str, usize)> {
        self.slots
            .iter()
            .map(|s| (s.name.as_str(), s.dim * s.history))
    }
}

pub struct ObservationManager {
    groups: Vec<ObsGroup>,
    num_envs: usize,
}

impl ObservationManager {
    pub fn build<'a>(
        groups: impl IntoIterator<Item = (&'a String, &'a ObsGroupCfg)>,
        registry: &Registry<dyn ObservationTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let n = b.num_envs;
        let mut out = Vec::new();
        for (gname, g) in groups {
            let mut slots = Vec::new();
            for (i, c) in g.terms.iter().enumerate() {
                b.field = format!("observations.{gname}.terms[{i}]");
                let name = c.name.clone().unwrap_or_else(|| c.term.clone());
                if slots.iter().any(|s: &Slot| s.name == name) {
                    return Err(b.error("name", format!("duplicate observation name `{name}`")));
                }
                let history = c.history_length.or(g.history_length).unwrap_or(1);
                if history == 0 {
                    return Err(b.error("history_length", "must be >= 1"));
                }
                if !c.scale.is_finite() {
                    return Err(b.error("scale", "not finite"));
                }
                if let Some([lo, hi]) = c.clip
                    && (lo.is_nan() || hi.is_nan() || lo > hi)
                {
                    return Err(b.error("clip", format!("[{lo}, {hi}] needs min <= max")));
                }
                match c.noise {
                    Some(NoiseCfg::Uniform { min, max })
                        if !(min <= max && min.is_finite() && max.is_finite()) =>
                    {
                        return Err(b.error(
                            "noise",
                            format!("uniform [{min}, {max}] needs finite min <= max"),
                        ));
                    }
                    Some(NoiseCfg::Gaussian { mean, std })
                        if !(std >= 0.0 && std.is_finite() && mean.is_finite()) =>
                    {
                        return Err(b.error(
                            "noise",
                            format!("gaussian std {std} must be finite and >= 0"),
                        ));
                    }
                    _ => {}
                }
                let term = registry.build(&c.term, &c.params, b)?;
                let dim = term.dim();
                slots.push(Slot {
                    name,
                    term,
                    dim,
                    noise: c.noise,
                    clip: c.clip,
                    scale: c.scale,
                    history,
                    value: vec![0.0; n * dim],
                    ring: vec![0.0; n * history * dim],
                    head: 0,
                    fill: vec![true; n],
                });
            }
            let dim = slots.iter().map(|s| s.dim * s.history).sum();
            out.push(ObsGroup {
                name: gname.clone(),
                slots,
                dim,
                enable_noise: g.enable_noise,
                rngs: EnvRngs::new(n, b.seed, &format!("observations.{gname}")),
                buf: vec![0.0; n * dim],
            });
        }
        Ok(ObservationManager {
            groups: out,
            num_envs: n,
        })
    }

    pub fn groups(&self) -> &[ObsGroup] {
        &self.groups
    }

    pub fn group(&self, name: &str) -> Option<&ObsGroup> {
        self.groups.iter().find(|g| g.name == name)
    }

    /// Computes every group into its buffer.
    pub fn compute(&mut self, ctx: &TermCtx) {
        let n = self.num_envs;
        for g in &mut self.groups {
            let mut col = 0;
            for s in &mut g.slots {
                s.term.compute(ctx, &mut s.value);
                let d = s.dim;
                for e in 0..n {
                    let v = &mut s.value[e * d..(e + 1) * d];
                    if g.enable_noise {
                        match s.noise {
                            Some(NoiseCfg::Uniform { min, max }) => {
                                v.iter_mut().for_each(|x| *x += g.rngs.uniform(e, min, max))
                            }
                            Some(NoiseCfg::Gaussian { mean, std }) => v
                                .iter_mut()
                                .for_each(|x| *x += g.rngs.gaussian(e, mean, std)),
                            None => {}
                        }
                    }
                    if let Some([lo, hi]) = s.clip {
                        // NaN stays NaN (clamp keeps it), caught by the trainer's finite check.
                        v.iter_mut().for_each(|x| *x = x.clamp(lo, hi));
                    }
                    if s.scale != 1.0 {
                        v.iter_mut().for_each(|x| *x *= s.scale);
                    }
                }
                let h = s.history;
                let next = (s.head + 1) % h;
                let row = g.dim;
                for e in 0..n {
                    let v = &s.value[e * d..(e + 1) * d];
                    let ring = &mut s.ring[e * h * d..(e + 1) * h * d];
                    if s.fill[e] {
                        ring.chunks_exact_mut(d).for_each(|c| c.copy_from_slice(v));
                        s.fill[e] = false;
                    } else {
                        ring[next * d..(next + 1) * d].copy_from_slice(v);
                    }
                    let dst = &mut g.buf[e * row + col..e * row + col + h * d];
                    for k in 0..h {
                        let slot = (next + 1 + k) % h;
                        dst[k * d..(k + 1) * d].copy_from_slice(&ring[slot * d..(slot + 1) * d]);
                    }
                }
                s.head = next;
                col += h * d;
            }
        }
    }

    /// Clears the history of `env_ids` (refilled by their next observation) and resets terms.
    pub fn reset(&mut self, env_ids: &[usize]) {
        for g in &mut self.groups {
            for s in &mut g.slots {
                env_ids.iter().for_each(|&e| s.fill[e] = true);
                s.term.reset(env_ids);
            }
        }
    }
}

/// Exact resume: per group its noise streams and last output, per term its last value, its
/// history ring (with the ring's head and fill flags) and the term's own state.
impl gbc_core::snapshot::Stateful for ObservationManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        for g in &self.groups {
            let mut gw = w.scope(&g.name);
            gw.put("rng", &g.rngs);
            gw.put("buf", &g.buf);
            for s in &g.slots {
                let mut sw = gw.scope(&s.name);
                sw.put("value", &s.value);
                sw.put("ring", &s.ring);
                sw.put("head", &s.head);
                sw.put("fill", &s.fill);
                s.term.snapshot(&mut sw.scope("term"));
            }
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        for g in self.groups.iter_mut() {
            let mut gr = r.scope(&g.name);
            gr.get("rng", &mut g.rngs)?;
            gr.get("buf", &mut g.buf)?;
            for s in g.slots.iter_mut() {
                let mut sr = gr.scope(&s.name);
                sr.get("value", &mut s.value)?;
                sr.get("ring", &mut s.ring)?;
                let mut head = 0usize;
                sr.get("head", &mut head)?;
                if head >= s.history.max(1) {
                    return Err(
                        sr.error("head", format!("{head} outside a history of {}", s.history))
                    );
                }
                s.head = head;
                sr.get("fill", &mut s.fill)?;
                s.term.restore(&mut sr.scope("term"))?;
            }
        }
        Ok(())
    }
}
