//! EventManager: `startup`, `reset` and `interval` event terms.

use gbc_core::Result;

use crate::config::{EventMode, EventTermCfg};
use crate::registry::Registry;
use crate::rng::EnvRngs;
use crate::term::{BuildCtx, EventCtx, EventTerm};

struct Entry {
    name: String,
    mode: EventMode,
    term: Box<dyn EventTerm>,
    interval: [f32; 2],
    /// `[N]` seconds to the next firing (interval mode).
    time_left: Vec<f32>,
}

pub struct EventManager {
    entries: Vec<Entry>,
    rngs: EnvRngs,
    /// Scratch list of envs to fire, preallocated to `N`.
    ids: Vec<usize>,
}

impl EventManager {
    pub fn build(
        cfgs: &[EventTermCfg],
        registry: &Registry<dyn EventTerm>,
        b: &mut BuildCtx,
    ) -> Result<Self> {
        let n = b.num_envs;
        let mut rngs = EnvRngs::new(n, b.seed, "events.interval");
        let mut entries: Vec<Entry> = Vec::new();
        for (i, c) in cfgs.iter().enumerate() {
            b.field = format!("events[{i}]");
            let name = c.name.clone().unwrap_or_else(|| c.term.clone());
            if entries.iter().any(|x| x.name == name) {
                return Err(b.error("name", format!("duplicate event name `{name}`")));
            }
            let interval = match (c.mode, c.interval_range_s) {
                (EventMode::Interval, Some([lo, hi])) if lo > 0.0 && lo <= hi && hi.is_finite() => {
                    [lo, hi]
                }
                (EventMode::Interval, Some(r)) => {
                    return Err(
                        b.error("interval_range_s", format!("{r:?} must be 0 < min <= max"))
                    );
                }
                (EventMode::Interval, None) => {
                    return Err(b.error("interval_range_s", "required for mode = \"interval\""));
                }
                (_, Some(_)) => {
                    return Err(b.error("interval_range_s", "only for mode = \"interval\""));
                }
                (_, None) => [0.0, 0.0],
            };
            let term = registry.build(&c.term, &c.params, b)?;
            let time_left = (0..n)
                .map(|e| rngs.uniform(e, interval[0], interval[1]))
                .collect();
            entries.push(Entry {
                name,
                mode: c.mode,
                term,
                interval,
                time_left,
            });
        }
        Ok(EventManager {
            entries,
            rngs,
            ids: Vec::with_capacity(n),
        })
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|e| e.name.as_str())
    }

    /// The `startup` events, for every env.
    pub fn startup(&mut self, ctx: &mut EventCtx) {
        self.ids.clear();
        self.ids.extend(0..ctx.env.num_envs);
        for en in self
            .entries
            .iter_mut()
            .filter(|en| en.mode == EventMode::Startup)
        {
            en.term.apply(ctx, &self.ids);
        }
    }

    /// The `reset` events for `env_ids`.
    pub fn reset(&mut self, ctx: &mut EventCtx, env_ids: &[usize]) {
        for en in self
            .entries
            .iter_mut()
            .filter(|en| en.mode == EventMode::Reset)
        {
            en.term.apply(ctx, env_ids);
        }
    }

    /// Advances the interval timers by `ctx.dt` and fires the due envs.
    pub fn interval(&mut self, ctx: &mut EventCtx) {
        for en in self
            .entries
            .iter_mut()
            .filter(|en| en.mode == EventMode::Interval)
        {
            self.ids.clear();
            for (e, t) in en.time_left.iter_mut().enumerate() {
                *t -= ctx.dt;
                if *t <= 0.0 {
                    self.ids.push(e);
                    *t = self.rngs.uniform(e, en.interval[0], en.interval[1]);
                }
            }
            if !self.ids.is_empty() {
                en.term.apply(ctx, &self.ids);
            }
        }
    }
}

/// Exact resume: the manager's random streams, each interval event's timers and each term's
/// own state (its random streams).
impl gbc_core::snapshot::Stateful for EventManager {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        w.put("rng", &self.rngs);
        for e in &self.entries {
            let mut s = w.scope(&format!("term.{}", e.name));
            s.put("time_left", &e.time_left);
            e.term.snapshot(&mut s);
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> Result<()> {
        r.get("rng", &mut self.rngs)?;
        for e in self.entries.iter_mut() {
            let mut s = r.scope(&format!("term.{}", e.name));
            s.get("time_left", &mut e.time_left)?;
            e.term.restore(&mut s)?;
        }
        Ok(())
    }
}
