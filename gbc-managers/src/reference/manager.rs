//! ReferenceObservationManager: owns the [`RefDataBuffer`] and the one reference assignment per
//! env, and computes the reference observation stream (`EnvState::reference.obs` / `.mask`).
//!
//! Per term: the key's selected columns at each look-ahead offset -> noise -> clip -> scale.
//! Rows of envs without a reference this step are zero (the `VecEnv` convention) and their mask
//! is false. Terms with `observe = false` are computed into their own buffer
//! ([`ReferenceObservationManager::term_values`]) but are not part of the stream.

use std::sync::Arc;

use gbc_core::components::Components;
use gbc_core::physics::RobotStateBatch;
use gbc_core::reference::ReferenceDataset;
use gbc_core::{CoreError, Result};

use super::{RefDataBuffer, RefKey, RefKeySet, RelKey};
use crate::components::{EnvState, RobotInfo};
use crate::config::{ClipWeighting, NoiseCfg, ReferenceCfg};
use crate::rng::EnvRngs;
use crate::term::BuildCtx;

/// Where a term's row comes from.
#[derive(Clone, Copy)]
enum Source {
    /// A dataset key of the frames (or of the buffer at a look-ahead time).
    Key(RefKey),
    /// The reference root against the robot's root.
    Rel(RelKey),
}

struct Slot {
    name: String,
    source: Source,
    /// Columns of the key's row taken, in order.
    cols: Vec<usize>,
    offsets: Vec<f32>,
    observe: bool,
    noise: Option<NoiseCfg>,
    clip: Option<[f32; 2]>,
    scale: f32,
    dim: usize,
    /// `[N, dim]`.
    value: Vec<f32>,
}

pub struct ReferenceObservationManager {
    cfg: ReferenceCfg,
    slots: Vec<Slot>,
    dim: usize,
    num_envs: usize,
    buffer: Option<RefDataBuffer>,
    assign_rngs: EnvRngs,
    noise_rngs: EnvRngs,
    /// One key row at a look-ahead time.
    scratch: Vec<f32>,
    /// One [`RelKey`] row.
    rel_scratch: [f32; 3],
    /// Cumulative clip weights for the draw.
    cdf: Vec<f32>,
    /// `clip_weighting` weight of each clip.
    base_weights: Vec<f32>,
    /// Running failure rate of each clip (`adaptive_sampling`).
    fail_rate: Vec<f32>,
    keys: RefKeySet,
}

impl ReferenceObservationManager {
    /// Checks and lays out the terms (no dataset needed: widths come from the robot).
    pub fn build(cfg: &ReferenceCfg, b: &mut BuildCtx) -> Result<Self> {
        let n = b.num_envs;
        let robot = b.robot;
        let (d, l, f) = (robot.num_dofs(), robot.link_names.len(), robot.feet.len());
        if !(0.0..=1.0).contains(&cfg.no_reference_fraction) {
            b.field = "reference".into();
            return Err(b.error("no_reference_fraction", "must be in [0, 1]"));
        }
        if !(cfg.command_window_s >= 0.0 && cfg.command_window_s <= 10.0) {
            b.field = "reference".into();
            return Err(b.error(
                "command_window_s",
                format!("{} must be in [0, 10] s", cfg.command_window_s),
            ));
        }
        if let Some(a) = &cfg.adaptive_sampling {
            b.field = "reference.adaptive_sampling".into();
            if !(a.floor > 0.0 && a.floor.is_finite()) {
                return Err(b.error("floor", format!("{} must be > 0", a.floor)));
            }
            if !(a.memory >= 1.0 && a.memory.is_finite()) {
                return Err(b.error("memory", format!("{} must be >= 1", a.memory)));
            }
        }
        let mut slots: Vec<Slot> = Vec::new();
        let mut max_w = 0;
        for (i, c) in cfg.terms.iter().enumerate() {
            b.field = format!("reference.terms[{i}]");
            let name = c.name.clone().unwrap_or_else(|| c.key.clone());
            if slots.iter().any(|s| s.name == name) {
                return Err(b.error("name", format!("duplicate reference term `{name}`")));
            }
            if c.offsets_s.is_empty() {
                return Err(b.error("offsets_s", "needs at least one offset"));
            }
            let (source, cols, world) = match RelKey::from_name(&c.key) {
                Some(rk) => {
                    if !(c.links.is_empty() && c.joints.is_empty()) {
                        return Err(
                            b.error("links", format!("`{}` has no columns to select", c.key))
                        );
                    }
                    b.use_reference_key(RefKey::RootPosW);
                    b.use_reference_key(RefKey::RootQuatW);
                    (Source::Rel(rk), (0..rk.width()).collect(), true)
                }
                None => {
                    let key = parse_ref_term_key(b, &c.key)?;
                    max_w = max_w.max(key.width(d, l, f));
                    let cols = super::select_columns(b, key, &c.links, &c.joints)?;
                    (Source::Key(key), cols, key.is_world())
                }
            };
            for &o in &c.offsets_s {
                if !(o.is_finite() && o >= 0.0) {
                    return Err(b.error("offsets_s", format!("{o} must be finite and >= 0")));
                }
                if o != 0.0 && world {
                    return Err(b.error(
                        "offsets_s",
                        format!(
                            "world-frame key `{}` only at offset 0 (its future pose is not \
                             integrated); use a body-frame key for look-ahead",
                            c.key
                        ),
                    ));
                }
            }
            check_noise(c.noise, b)?;
            if !c.scale.is_finite() {
                return Err(b.error("scale", "must be finite"));
            }
            let dim = cols.len() * c.offsets_s.len();
            slots.push(Slot {
                name,
                source,
                cols,
                offsets: c.offsets_s.clone(),
                observe: c.observe,
                noise: c.noise,
                clip: c.clip,
                scale: c.scale,
                dim,
                value: vec![0.0; n * dim],
            });
        }
        let dim = slots.iter().filter(|s| s.observe).map(|s| s.dim).sum();
        // Built last: every other term has declared its keys by now.
        // The AMP keys too: the discriminator's reference transitions come from this buffer.
        let mut keys = b
            .reference_keys
            .union(RefKeySet::root())
            .union(crate::amp::keys());
        if cfg.base_state_from_reference {
            keys.insert(RefKey::ProjectedGravityB);
        }
        Ok(ReferenceObservationManager {
            cfg: cfg.clone(),
            slots,
            dim,
            num_envs: n,
            buffer: None,
            assign_rngs: EnvRngs::new(n, b.seed, "reference.assign"),
            noise_rngs: EnvRngs::new(n, b.seed, "reference.noise"),
            scratch: vec![0.0; max_w],
            rel_scratch: [0.0; 3],
            cdf: Vec::new(),
            base_weights: Vec::new(),
            fail_rate: Vec::new(),
            keys,
        })
    }

    /// The keys the frames hold (declared by the terms, plus the root keys).
    pub fn keys(&self) -> RefKeySet {
        self.keys
    }

    /// Loads the dataset into the buffer.
    pub fn attach(
        &mut self,
        dataset: Arc<ReferenceDataset>,
        robot: &RobotInfo,
        dt: f32,
    ) -> Result<()> {
        let buf = RefDataBuffer::new(
            dataset,
            robot,
            self.num_envs,
            dt,
            super::buffer::BufferOptions {
                mode: self.cfg.mode,
                integration: self.cfg.root_integration,
                include_mirrored: self.cfg.include_mirrored,
                keys: self.keys,
            },
        )?;
        self.base_weights = buf
            .clips()
            .iter()
            .map(|c| match self.cfg.clip_weighting {
                ClipWeighting::Uniform => 1.0,
                ClipWeighting::Duration => c.duration_s(),
            })
            .collect();
        self.fail_rate = vec![0.0; self.base_weights.len()];
        self.update_cdf();
        if self.cdf.last().is_none_or(|&acc| acc <= 0.0) {
            return Err(CoreError::Invalid {
                context: "reference.clip_weighting".into(),
                message: "every clip has zero duration".into(),
            });
        }
        self.buffer = Some(buf);
        Ok(())
    }

    pub fn cfg(&self) -> &ReferenceCfg {
        &self.cfg
    }

    pub fn buffer(&self) -> Option<&RefDataBuffer> {
        self.buffer.as_ref()
    }

    /// Width of the reference observation (observed terms).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// `(name, columns)` of the observed terms, in stream order.
    pub fn layout(&self) -> impl Iterator<Item = (&str, usize)> {
        self.slots
            .iter()
            .filter(|s| s.observe)
            .map(|s| (s.name.as_str(), s.dim))
    }

    /// `[N, dim]` of term `name` (observed or not) after noise, clip and scale.
    pub fn term_values(&self, name: &str) -> Option<&[f32]> {
        self.slots
            .iter()
            .find(|s| s.name == name)
            .map(|s| s.value.as_slice())
    }

    fn update_cdf(&mut self) {
        let floor = self.cfg.adaptive_sampling.map(|a| a.floor);
        let mut acc = 0.0;
        self.cdf = self
            .base_weights
            .iter()
            .zip(&self.fail_rate)
            .map(|(&w, &f)| {
                acc += floor.map_or(w, |fl| w * (fl + f));
                acc
            })
            .collect();
    }

    /// Per clip `(name, failure rate)` of `adaptive_sampling` (empty without it or a dataset).
    pub fn clip_failure_rates(&self) -> Vec<(&str, f32)> {
        match (&self.buffer, &self.cfg.adaptive_sampling) {
            (Some(b), Some(_)) => b
                .clips()
                .iter()
                .map(|c| c.name.as_str())
                .zip(self.fail_rate.iter().copied())
                .collect(),
            _ => Vec::new(),
        }
    }

    /// The training state of `adaptive_sampling` (per-clip failure rates); `None` without it.
    pub fn failure_state(&self) -> Option<&[f32]> {
        self.cfg
            .adaptive_sampling
            .and(self.buffer.as_ref())
            .map(|_| self.fail_rate.as_slice())
    }

    /// Whether `s` fits [`Self::failure_state`]: one rate in `[0, 1]` per clip.
    pub fn check_failure_state(&self, s: &[f64]) -> std::result::Result<(), String> {
        if s.len() != self.fail_rate.len() || s.iter().any(|x| !(0.0..=1.0).contains(x)) {
            return Err(format!(
                "expected {} failure rates in [0, 1] (one per clip), got {s:?}",
                self.fail_rate.len()
            ));
        }
        Ok(())
    }

    /// Restores [`Self::failure_state`] ([`Self::check_failure_state`] first).
    pub fn load_failure_state(&mut self, s: &[f64]) -> std::result::Result<(), String> {
        self.check_failure_state(s)?;
        self.fail_rate = s.iter().map(|&x| x as f32).collect();
        self.update_cdf();
        Ok(())
    }

    /// Draws the assignment of each env in `ids` (has-reference, clip, start time). Without a
    /// dataset every env is without reference. `terminated`: `[N]` how the envs' episodes
    /// ended, which `adaptive_sampling` counts for the clips they ran before it draws.
    pub fn assign(&mut self, ids: &[usize], terminated: &[bool]) {
        if let (Some(a), Some(buf)) = (self.cfg.adaptive_sampling, &self.buffer) {
            // An env that has had no reference yet (the first reset included) ran no clip.
            for &e in ids {
                if buf.has_reference(e) {
                    let c = buf.clip_of(e);
                    let fail = terminated.get(e).copied().unwrap_or(false) as u8 as f32;
                    self.fail_rate[c] += (fail - self.fail_rate[c]) / a.memory;
                }
            }
            self.update_cdf();
        }
        let Some(buf) = &mut self.buffer else {
            return;
        };
        let total = self.cdf.last().copied().unwrap_or(1.0);
        for &e in ids {
            let has = !self
                .assign_rngs
                .bernoulli(e, self.cfg.no_reference_fraction);
            let u = self.assign_rngs.uniform(e, 0.0, total);
            let clip = self
                .cdf
                .iter()
                .position(|&c| u < c)
                .unwrap_or(self.cdf.len() - 1);
            let dur = buf.clips()[clip].duration_s();
            let start = if self.cfg.random_start {
                self.assign_rngs.uniform(e, 0.0, dur)
            } else {
                0.0
            };
            buf.assign(e, clip, start, has);
        }
    }

    /// True when env `e` is reset into its reference state.
    pub fn resets_from_reference(&self, e: usize) -> bool {
        self.cfg.reset_from_reference && self.buffer.as_ref().is_some_and(|b| b.has_reference(e))
    }

    /// Appends env `e`'s reference reset state to `s` (see [`RefDataBuffer::reset_state`]).
    pub fn push_reset_state(&self, e: usize, s: &mut RobotStateBatch) {
        if let Some(b) = &self.buffer {
            b.reset_state(e, s);
        }
    }

    /// After the physics reset of `ids`: starts their root integration at the pose they were
    /// reset to and fills their frames and mask at the start time.
    pub fn begin_episodes(&mut self, ids: &[usize], comps: &Components, env: &mut EnvState) {
        let r = &mut env.reference;
        for &e in ids {
            let ok = match &mut self.buffer {
                Some(b) => {
                    let p = &comps.root.pos_w[3 * e..3 * e + 3];
                    let q = &comps.root.quat_w[4 * e..4 * e + 4];
                    b.begin_episode(
                        e,
                        [p[0], p[1], p[2]],
                        [q[0], q[1], q[2], q[3]],
                        &mut r.frames,
                    )
                }
                None => false,
            };
            r.mask[e] = ok;
            r.has_reference[e] = self.buffer.as_ref().is_some_and(|b| b.has_reference(e));
        }
    }

    /// One control step of reference time for every env (the counters stage).
    pub fn advance(&mut self, env: &mut EnvState) {
        if let Some(b) = &mut self.buffer {
            let r = &mut env.reference;
            b.advance(&mut r.frames, &mut r.mask);
        }
    }

    /// Where a reference is available: command = the reference's `[v_x, v_y, w_z]` (body), at
    /// the current frame or averaged over `command_window_s` around it.
    pub fn override_commands(&self, env: &mut EnvState) {
        let Some(b) = self.buffer.as_ref().filter(|_| self.cfg.override_commands) else {
            return;
        };
        let r = &env.reference;
        let window = self.cfg.command_window_s;
        // Samples every ~50 ms across the window, both ends included.
        let k = if window > 0.0 {
            (window / 0.05).ceil() as usize + 1
        } else {
            1
        };
        for e in 0..self.num_envs {
            if !r.mask[e] {
                continue;
            }
            let cmd = if k == 1 {
                let v = r.frames.row(RefKey::RootLinVelB, e);
                let w = r.frames.row(RefKey::RootAngVelB, e);
                [v[0], v[1], w[2]]
            } else {
                let (clip, t) = (b.clip_of(e), b.time_of(e));
                let (mut v, mut w, mut sum) = ([0.0f32; 3], [0.0f32; 3], [0.0f32; 3]);
                for i in 0..k {
                    let dt = window * (i as f32 / (k - 1) as f32 - 0.5);
                    let loc = b.locate(clip, t + dt);
                    b.sample(RefKey::RootLinVelB, loc, &mut v);
                    b.sample(RefKey::RootAngVelB, loc, &mut w);
                    sum[0] += v[0];
                    sum[1] += v[1];
                    sum[2] += w[2];
                }
                sum.map(|x| x / k as f32)
            };
            env.commands.vel[3 * e..3 * e + 3].copy_from_slice(&cmd);
        }
    }

    /// The reference stream's mirror map (`None` when a term's key has none): per observed
    /// term, its selected columns' map repeated over the look-ahead offsets.
    pub fn mirror_map(&self, m: &crate::term::Mirror) -> Option<gbc_core::vec_env::MirrorMap> {
        let mut map = gbc_core::vec_env::MirrorMap {
            src: Vec::with_capacity(self.dim),
            sign: Vec::with_capacity(self.dim),
        };
        let mut off = 0;
        for s in self.slots.iter().filter(|s| s.observe) {
            let row = match s.source {
                Source::Key(k) => m.key_row(k)?,
                Source::Rel(k) => k.mirror(),
            };
            let t = crate::term::Mirror::select(&row, &s.cols)?;
            let nc = s.cols.len();
            for k in 0..s.offsets.len() {
                for &(c, sign) in &t {
                    map.src.push(off + k * nc + c);
                    map.sign.push(sign);
                }
            }
            off += s.dim;
        }
        Some(map)
    }

    /// Computes every term and writes the reference observation stream into `env.reference.obs`
    /// (`comps`: the robot's root, for the [`RelKey`] terms).
    pub fn compute(&mut self, env: &mut EnvState, comps: &Components) {
        let n = self.num_envs;
        let r = &mut env.reference;
        r.base_from_reference = self.cfg.base_state_from_reference;
        let row = self.dim;
        let mut col = 0;
        for s in &mut self.slots {
            let nc = s.cols.len();
            for e in 0..n {
                let v = &mut s.value[e * s.dim..(e + 1) * s.dim];
                if !r.mask[e] {
                    v.fill(0.0);
                    continue;
                }
                for (k, &o) in s.offsets.iter().enumerate() {
                    let dst = &mut v[k * nc..(k + 1) * nc];
                    let src: &[f32] = match (s.source, &self.buffer, o == 0.0) {
                        (Source::Rel(k), _, _) => {
                            let p = &comps.root.pos_w[3 * e..3 * e + 3];
                            let q = &comps.root.quat_w[4 * e..4 * e + 4];
                            let w = &mut self.rel_scratch[..k.width()];
                            k.compute(
                                &r.frames,
                                e,
                                [p[0], p[1], p[2]],
                                [q[0], q[1], q[2], q[3]],
                                r.base_from_reference,
                                w,
                            );
                            w
                        }
                        (Source::Key(key), Some(b), false) => {
                            let loc = b.locate(b.clip_of(e), b.time_of(e) + o);
                            let w = &mut self.scratch[..r.frames.width(key).max(1)];
                            b.sample(key, loc, w);
                            w
                        }
                        (Source::Key(key), _, _) => r.frames.row(key, e),
                    };
                    for (d, &c) in dst.iter_mut().zip(&s.cols) {
                        *d = src[c];
                    }
                }
                if self.cfg.enable_noise {
                    match s.noise {
                        Some(NoiseCfg::Uniform { min, max }) => v
                            .iter_mut()
                            .for_each(|x| *x += self.noise_rngs.uniform(e, min, max)),
                        Some(NoiseCfg::Gaussian { mean, std }) => v
                            .iter_mut()
                            .for_each(|x| *x += self.noise_rngs.gaussian(e, mean, std)),
                        None => {}
                    }
                }
                if let Some([lo, hi]) = s.clip {
                    v.iter_mut().for_each(|x| *x = x.clamp(lo, hi));
                }
                if s.scale != 1.0 {
                    v.iter_mut().for_each(|x| *x *= s.scale);
                }
            }
            if s.observe {
                for e in 0..n {
                    r.obs[e * row + col..e * row + col + s.dim]
                        .copy_from_slice(&s.value[e * s.dim..(e + 1) * s.dim]);
                }
                col += s.dim;
            }
        }
    }
}

/// A dataset key or a [`RelKey`] by name, or an error listing both.
fn parse_ref_term_key(b: &BuildCtx, name: &str) -> Result<RefKey> {
    if let Some(k) = RefKey::from_name(name) {
        return Ok(k);
    }
    let known: Vec<&str> = RefKey::ALL
        .iter()
        .map(|k| k.name())
        .chain(RelKey::ALL.iter().map(|k| k.name()))
        .collect();
    let hint = gbc_core::config::closest(name, known.iter().copied())
        .map(|s| format!(" (did you mean `{s}`?)"))
        .unwrap_or_default();
    Err(b.error(
        "key",
        format!(
            "unknown reference key `{name}`{hint}; known: {}",
            known.join(", ")
        ),
    ))
}

fn check_noise(noise: Option<NoiseCfg>, b: &BuildCtx) -> Result<()> {
    match noise {
        Some(NoiseCfg::Uniform { min, max })
            if !(min.is_finite() && max.is_finite() && min <= max) =>
        {
            Err(b.error(
                "noise",
                format!("uniform [{min}, {max}] needs finite min <= max"),
            ))
        }
        Some(NoiseCfg::Gaussian { mean, std })
            if !(std >= 0.0 && std.is_finite() && mean.is_finite()) =>
        {
            Err(b.error(
                "noise",
                format!("gaussian std {std} must be finite and >= 0"),
            ))
        }
        _ => Ok(()),
    }
}

/// Exact resume: the assignment and noise streams, each term's last value and the buffer's
/// per-env cursors (clip, start time, steps, root integration).
impl gbc_core::snapshot::Stateful for ReferenceObservationManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("assign_rng", &self.assign_rngs);
        w.put("noise_rng", &self.noise_rngs);
        for s in &self.slots {
            w.put(&format!("term.{}.value", s.name), &s.value);
        }
        if let Some(b) = &self.buffer {
            w.put("buffer", b);
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        r.get("assign_rng", &mut self.assign_rngs)?;
        r.get("noise_rng", &mut self.noise_rngs)?;
        for s in self.slots.iter_mut() {
            r.get(&format!("term.{}.value", s.name), &mut s.value)?;
        }
        if let Some(b) = &mut self.buffer {
            r.get("buffer", b)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{Fixture, reference_clip, reference_dataset};

    #[test]
    fn adaptive_sampling_draws_the_failing_clip_more() {
        let n = 64;
        let mut fx = Fixture::new(n, 2, 3);
        let cfg: ReferenceCfg =
            toml::from_str("adaptive_sampling = { floor = 0.25, memory = 20.0 }").unwrap();
        let robot = fx.robot.clone();
        let clip = |name: &str| {
            reference_clip(&robot, name, 10.0, 21, None, &|k, _, _, row| {
                if k == RefKey::RootHeight {
                    row[0] = 1.0;
                }
            })
        };
        let ds = reference_dataset(&robot, vec![clip("easy"), clip("hard")]);
        let mut m = ReferenceObservationManager::build(&cfg, &mut fx.build()).unwrap();
        m.attach(ds, &robot, 0.02).unwrap();
        let ids: Vec<usize> = (0..n).collect();
        let on_hard = |m: &ReferenceObservationManager| -> Vec<bool> {
            let b = m.buffer().unwrap();
            ids.iter().map(|&e| b.clip_of(e) == 1).collect()
        };
        // The first draw has no outcomes yet (nothing ran): the plain weighting.
        m.assign(&ids, &vec![true; n]);
        let first = on_hard(&m).iter().filter(|&&h| h).count();
        assert!((16..48).contains(&first), "{first}");
        assert_eq!(m.clip_failure_rates()[1].1, 0.0);
        // Every episode on "hard" fails, none on "easy".
        for _ in 0..40 {
            let fails = on_hard(&m);
            m.assign(&ids, &fails);
        }
        let rates = m.clip_failure_rates();
        assert_eq!(rates[0], ("easy", 0.0));
        assert!(rates[1].1 > 0.95, "{rates:?}");
        // Weights 0.25 : 1.25, so ~5/6 of the draws go to "hard".
        let hard = on_hard(&m).iter().filter(|&&h| h).count();
        assert!(hard > 44, "{hard} of {n}");
        // The rates round-trip through the training state; bad ones are refused.
        let s: Vec<f64> = m
            .failure_state()
            .unwrap()
            .iter()
            .map(|&x| x as f64)
            .collect();
        let mut m2 = ReferenceObservationManager::build(&cfg, &mut fx.build()).unwrap();
        m2.attach(
            reference_dataset(&robot, vec![clip("easy"), clip("hard")]),
            &robot,
            0.02,
        )
        .unwrap();
        m2.load_failure_state(&s).unwrap();
        assert_eq!(m2.cdf, m.cdf);
        assert!(m2.load_failure_state(&[0.5]).is_err());
        assert!(m2.load_failure_state(&[0.5, 1.5]).is_err());
        // Off by default: no state, no rates.
        let plain: ReferenceCfg = toml::from_str("").unwrap();
        let m3 = ReferenceObservationManager::build(&plain, &mut fx.build()).unwrap();
        assert!(m3.failure_state().is_none() && m3.clip_failure_rates().is_empty());
    }
}
