//! Reference motion for imitation (paper IV-A): the [`RefDataBuffer`] holding every clip of a
//! dataset, the per-env reference frames it fills ([`ReferenceFrames`]) and the
//! [`ReferenceObservationManager`] that turns them into the reference observation stream.
//!
//! One assignment per env (clip, start time, has-reference flag) lives in the buffer and is
//! shared by everything that reads the reference: the reset state (reference-state
//! initialization), the reference observation, the observation groups (`reference_key` term),
//! the imitation rewards and terminations, and the velocity-command override. No consumer draws
//! its own clip.

pub mod buffer;
pub mod manager;

pub use buffer::{BufferOptions, RefDataBuffer};
pub use manager::ReferenceObservationManager;

/// The per-frame keys of a reference clip (`gbc_core::reference::KEYS`) the managers use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefKey {
    RootPosW,
    RootQuatW,
    RootLinVelW,
    RootAngVelW,
    RootLinVelB,
    RootAngVelB,
    ProjectedGravityB,
    RootHeight,
    DofPos,
    DofVel,
    LinkPosW,
    LinkQuatW,
    LinkPosB,
    LinkLinVelW,
    FeetContact,
    FeetPhase,
}

/// A set of [`RefKey`]s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RefKeySet(u32);

impl RefKeySet {
    pub fn all() -> Self {
        RefKeySet((1 << RefKey::ALL.len()) - 1)
    }

    pub fn insert(&mut self, k: RefKey) {
        self.0 |= 1 << k.index();
    }

    pub fn contains(self, k: RefKey) -> bool {
        self.0 & (1 << k.index()) != 0
    }

    /// The root keys, which the buffer always fills (cheap, and needed by the command override
    /// and the toddler assist).
    pub fn root() -> Self {
        let mut s = RefKeySet::default();
        for k in [
            RefKey::RootPosW,
            RefKey::RootQuatW,
            RefKey::RootLinVelW,
            RefKey::RootAngVelW,
            RefKey::RootLinVelB,
            RefKey::RootAngVelB,
            RefKey::RootHeight,
        ] {
            s.insert(k);
        }
        s
    }

    pub fn union(self, o: RefKeySet) -> Self {
        RefKeySet(self.0 | o.0)
    }
}

/// How a key's row is laid out, in robot sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefLayout {
    /// `k` values.
    Fixed(usize),
    /// One value per DoF.
    Dofs,
    /// `k` values per link.
    Links(usize),
    /// `k` values per foot.
    Feet(usize),
}

impl RefKey {
    pub const ALL: [RefKey; 16] = [
        RefKey::RootPosW,
        RefKey::RootQuatW,
        RefKey::RootLinVelW,
        RefKey::RootAngVelW,
        RefKey::RootLinVelB,
        RefKey::RootAngVelB,
        RefKey::ProjectedGravityB,
        RefKey::RootHeight,
        RefKey::DofPos,
        RefKey::DofVel,
        RefKey::LinkPosW,
        RefKey::LinkQuatW,
        RefKey::LinkPosB,
        RefKey::LinkLinVelW,
        RefKey::FeetContact,
        RefKey::FeetPhase,
    ];

    /// Dataset key name.
    pub fn name(self) -> &'static str {
        match self {
            RefKey::RootPosW => "root_pos_w",
            RefKey::RootQuatW => "root_quat_w",
            RefKey::RootLinVelW => "root_lin_vel_w",
            RefKey::RootAngVelW => "root_ang_vel_w",
            RefKey::RootLinVelB => "root_lin_vel_b",
            RefKey::RootAngVelB => "root_ang_vel_b",
            RefKey::ProjectedGravityB => "projected_gravity_b",
            RefKey::RootHeight => "root_height",
            RefKey::DofPos => "dof_pos",
            RefKey::DofVel => "dof_vel",
            RefKey::LinkPosW => "link_pos_w",
            RefKey::LinkQuatW => "link_quat_w",
            RefKey::LinkPosB => "link_pos_b",
            RefKey::LinkLinVelW => "link_lin_vel_w",
            RefKey::FeetContact => "feet_contact",
            RefKey::FeetPhase => "feet_phase",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_name(name: &str) -> Option<RefKey> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    pub fn layout(self) -> RefLayout {
        match self {
            RefKey::RootQuatW => RefLayout::Fixed(4),
            RefKey::RootHeight => RefLayout::Fixed(1),
            RefKey::RootPosW
            | RefKey::RootLinVelW
            | RefKey::RootAngVelW
            | RefKey::RootLinVelB
            | RefKey::RootAngVelB
            | RefKey::ProjectedGravityB => RefLayout::Fixed(3),
            RefKey::DofPos | RefKey::DofVel => RefLayout::Dofs,
            RefKey::LinkQuatW => RefLayout::Links(4),
            RefKey::LinkPosW | RefKey::LinkPosB | RefKey::LinkLinVelW => RefLayout::Links(3),
            RefKey::FeetContact => RefLayout::Feet(1),
            RefKey::FeetPhase => RefLayout::Feet(2),
        }
    }

    /// Row width for `d` DoFs, `l` links, `f` feet.
    pub fn width(self, d: usize, l: usize, f: usize) -> usize {
        match self.layout() {
            RefLayout::Fixed(k) => k,
            RefLayout::Dofs => d,
            RefLayout::Links(k) => l * k,
            RefLayout::Feet(k) => f * k,
        }
    }

    /// World-frame keys: the frames hold them in the *env's* world frame (re-integrated root,
    /// see [`RefDataBuffer`]), not in the frame the clip was recorded in.
    pub fn is_world(self) -> bool {
        matches!(
            self,
            RefKey::RootPosW
                | RefKey::RootQuatW
                | RefKey::RootLinVelW
                | RefKey::RootAngVelW
                | RefKey::LinkPosW
                | RefKey::LinkQuatW
                | RefKey::LinkLinVelW
        )
    }
}

/// Reference observation keys computed against the robot's own root (not dataset keys): where
/// the reference root is as seen from the robot. The body-frame keys say how the reference
/// moves, not where it is, so a policy fed only those drifts off the reference's path with
/// nothing in its input to correct it; these close that loop. World-frame reference root
/// ([`RefKey::RootPosW`], [`RefKey::RootQuatW`], re-integrated from the reset pose) against the
/// robot's root; offset 0 only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RelKey {
    /// `p_ref - p_robot` in the robot's heading frame (yaw only; x forward, z up), m.
    RootPosRelH,
    /// `[sin, cos]` of the heading error `heading(q_ref) - heading(q_robot)`.
    HeadingRel,
}

impl RelKey {
    pub const ALL: [RelKey; 2] = [RelKey::RootPosRelH, RelKey::HeadingRel];

    pub fn name(self) -> &'static str {
        match self {
            RelKey::RootPosRelH => "root_pos_rel_h",
            RelKey::HeadingRel => "heading_rel",
        }
    }

    pub fn from_name(name: &str) -> Option<RelKey> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    pub fn width(self) -> usize {
        match self {
            RelKey::RootPosRelH => 3,
            RelKey::HeadingRel => 2,
        }
    }

    /// The left-right mirror of a row: the position is a polar vector in a yaw frame (`y`
    /// flips), the heading error changes sign (`sin` flips).
    pub fn mirror(self) -> Vec<(usize, f32)> {
        match self {
            RelKey::RootPosRelH => crate::term::Mirror::vector(false),
            RelKey::HeadingRel => vec![(0, -1.0), (1, 1.0)],
        }
    }

    /// The row for env `e`: the reference root of `frames` against the robot root `(p, q)`
    /// (world frame). `base_from_reference` (the fixed-base stage) stands the robot's base in
    /// the reference's, so the row is the zero offset.
    pub fn compute(
        self,
        frames: &ReferenceFrames,
        e: usize,
        p: [f32; 3],
        q: [f32; 4],
        base_from_reference: bool,
        out: &mut [f32],
    ) {
        if base_from_reference {
            match self {
                RelKey::RootPosRelH => out.fill(0.0),
                RelKey::HeadingRel => out.copy_from_slice(&[0.0, 1.0]),
            }
            return;
        }
        let psi = heading(q);
        match self {
            RelKey::RootPosRelH => {
                let pr = frames.row(RefKey::RootPosW, e);
                let d = [pr[0] - p[0], pr[1] - p[1], pr[2] - p[2]];
                let (s, c) = psi.sin_cos();
                out.copy_from_slice(&[c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]);
            }
            RelKey::HeadingRel => {
                let qr = frames.row(RefKey::RootQuatW, e);
                let dpsi = heading([qr[0], qr[1], qr[2], qr[3]]) - psi;
                let (s, c) = dpsi.sin_cos();
                out.copy_from_slice(&[s, c]);
            }
        }
    }
}

/// Columns of `key`'s row selected by link (`link_*` keys) or joint (`dof_*` keys) regexes; all
/// columns when both are empty.
///
/// Also declares `key` as read ([`crate::term::BuildCtx::use_reference_key`]).
pub fn select_columns(
    b: &mut crate::term::BuildCtx,
    key: RefKey,
    links: &[String],
    joints: &[String],
) -> gbc_core::Result<Vec<usize>> {
    b.use_reference_key(key);
    let r = b.robot;
    match key.layout() {
        RefLayout::Links(k) => {
            if !joints.is_empty() {
                return Err(b.error("joints", "only for `dof_*` keys"));
            }
            let l = b.select_links(links)?;
            Ok(l.iter().flat_map(|&m| m * k..(m + 1) * k).collect())
        }
        RefLayout::Dofs => {
            if !links.is_empty() {
                return Err(b.error("links", "only for `link_*` keys"));
            }
            b.select_dofs(joints)
        }
        _ => {
            if !(links.is_empty() && joints.is_empty()) {
                return Err(b.error("links", "only for `link_*` / `dof_*` keys"));
            }
            Ok((0..key.width(r.num_dofs(), r.link_names.len(), r.feet.len())).collect())
        }
    }
}

/// A key by name, or a config error at `field` listing the known keys.
pub fn parse_key(b: &crate::term::BuildCtx, field: &str, name: &str) -> gbc_core::Result<RefKey> {
    RefKey::from_name(name).ok_or_else(|| {
        let hint = gbc_core::config::closest(name, RefKey::ALL.iter().map(|k| k.name()))
            .map(|s| format!(" (did you mean `{s}`?)"))
            .unwrap_or_default();
        let known: Vec<&str> = RefKey::ALL.iter().map(|k| k.name()).collect();
        b.error(
            field,
            format!(
                "unknown reference key `{name}`{hint}; known: {}",
                known.join(", ")
            ),
        )
    })
}

/// The reference of every env at the current time: one `[N, width]` array per [`RefKey`], in
/// the robot's DoF / link / foot order. Written by the [`RefDataBuffer`], read by terms.
///
/// Only the keys some term declared when it was built (`BuildCtx::use_reference_key`, done by
/// [`select_columns`]) plus the root keys are filled each step; reading another key is a
/// debug assertion (a custom term that forgot to declare its key).
#[derive(Clone, Debug, Default)]
pub struct ReferenceFrames {
    pub num_envs: usize,
    values: Vec<Vec<f32>>,
    widths: Vec<usize>,
    filled: RefKeySet,
}

/// Exact resume: every key's `[N, width]` array under the key's name (unfilled keys are zero
/// and stay so).
impl gbc_core::snapshot::Stateful for ReferenceFrames {
    fn save_state(&self, w: &mut gbc_core::snapshot::SnapshotWriter) {
        for (k, v) in RefKey::ALL.iter().zip(&self.values) {
            w.f32s(k.name(), v);
        }
    }

    fn load_state(&mut self, r: &mut gbc_core::snapshot::SnapshotReader) -> gbc_core::Result<()> {
        for (k, v) in RefKey::ALL.iter().zip(self.values.iter_mut()) {
            r.f32s_into(k.name(), v)?;
        }
        Ok(())
    }
}

impl ReferenceFrames {
    /// Zeroed frames (identity quaternions, gravity `[0, 0, -1]`) for `n` envs, `d` DoFs, `l` links, `f` feet.
    pub fn new(n: usize, d: usize, l: usize, f: usize) -> Self {
        let widths: Vec<usize> = RefKey::ALL.iter().map(|k| k.width(d, l, f)).collect();
        let values = RefKey::ALL
            .iter()
            .zip(&widths)
            .map(|(k, &w)| {
                let mut v = vec![0.0; n * w];
                if matches!(k, RefKey::RootQuatW | RefKey::LinkQuatW) {
                    v.iter_mut().step_by(4).for_each(|x| *x = 1.0);
                }
                if *k == RefKey::ProjectedGravityB {
                    v.iter_mut().skip(2).step_by(3).for_each(|x| *x = -1.0);
                }
                v
            })
            .collect();
        ReferenceFrames {
            num_envs: n,
            values,
            widths,
            filled: RefKeySet::all(),
        }
    }

    /// The keys the buffer fills (see the type's documentation).
    pub fn filled(&self) -> RefKeySet {
        self.filled
    }

    pub fn set_filled(&mut self, keys: RefKeySet) {
        self.filled = keys.union(RefKeySet::root());
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    pub fn width(&self, k: RefKey) -> usize {
        self.widths[k.index()]
    }

    /// `[N, width]` of `k`.
    pub fn get(&self, k: RefKey) -> &[f32] {
        debug_assert!(
            self.filled.contains(k),
            "reference key `{}` not filled",
            k.name()
        );
        &self.values[k.index()]
    }

    /// Env `e`'s row of `k`.
    #[inline]
    pub fn row(&self, k: RefKey, e: usize) -> &[f32] {
        debug_assert!(
            self.filled.contains(k),
            "reference key `{}` is read but no term declared it (BuildCtx::use_reference_key)",
            k.name()
        );
        let w = self.widths[k.index()];
        &self.values[k.index()][e * w..(e + 1) * w]
    }

    #[inline]
    pub fn row_mut(&mut self, k: RefKey, e: usize) -> &mut [f32] {
        let w = self.widths[k.index()];
        &mut self.values[k.index()][e * w..(e + 1) * w]
    }
}

/// Spherical linear interpolation of unit quaternions (shortest arc); normalized lerp when the
/// two are close (consecutive frames), where it matches slerp to 1e-4 rad.
pub fn quat_slerp(a: [f32; 4], b: [f32; 4], t: f32) -> [f32; 4] {
    let mut dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let b = if dot < 0.0 {
        dot = -dot;
        [-b[0], -b[1], -b[2], -b[3]]
    } else {
        b
    };
    // Consecutive frames are close: normalized lerp is within 1e-4 rad of slerp below ~0.25
    // rad apart (dot > 0.992) and needs no trigonometry.
    let (wa, wb) = if dot > 0.992 {
        (1.0 - t, t)
    } else {
        let theta = dot.min(1.0).acos();
        let s = theta.sin();
        (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s)
    };
    gbc_core::math::quat_normalize([
        wa * a[0] + wb * b[0],
        wa * a[1] + wb * b[1],
        wa * a[2] + wb * b[2],
        wa * a[3] + wb * b[3],
    ])
}

/// Heading (yaw, rad) of a rotation: the angle of its x axis projected on the ground plane
/// (the yaw of the z-y-x Euler decomposition).
#[inline]
pub fn heading(q: [f32; 4]) -> f32 {
    let u = gbc_core::math::quat_rotate(q, [1.0, 0.0, 0.0]);
    u[1].atan2(u[0])
}

/// Rotation about the world z axis.
#[inline]
pub fn quat_from_yaw(yaw: f32) -> [f32; 4] {
    let (s, c) = (0.5 * yaw).sin_cos();
    [c, 0.0, 0.0, s]
}

/// `q` with its heading removed (`Rz(-heading(q)) q`): roll and pitch only.
#[inline]
pub fn tilt(q: [f32; 4]) -> [f32; 4] {
    gbc_core::math::quat_mul(quat_from_yaw(-heading(q)), q)
}

/// Rate of change of [`heading`] of `q` rotating at the body-frame angular velocity `w_b`.
/// Falls back to the world z rate when the x axis points (almost) straight up or down.
#[inline]
pub fn heading_rate(q: [f32; 4], w_b: [f32; 3]) -> f32 {
    use gbc_core::math::quat_rotate;
    let u = quat_rotate(q, [1.0, 0.0, 0.0]);
    let w = quat_rotate(q, w_b);
    // du/dt = w x u; d/dt atan2(u_y, u_x) = (u_x du_y - u_y du_x) / (u_x^2 + u_y^2).
    let du = [
        w[1] * u[2] - w[2] * u[1],
        w[2] * u[0] - w[0] * u[2],
        w[0] * u[1] - w[1] * u[0],
    ];
    let r2 = u[0] * u[0] + u[1] * u[1];
    if r2 > 1e-6 {
        (u[0] * du[1] - u[1] * du[0]) / r2
    } else {
        w[2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gbc_core::math::{quat_angle_between, quat_from_axis_angle, quat_mul};

    #[test]
    fn slerp_heading_and_tilt() {
        let a = quat_from_yaw(0.2);
        let b = quat_from_yaw(1.0);
        let m = quat_slerp(a, b, 0.25);
        assert!(quat_angle_between(m, quat_from_yaw(0.4)) < 1e-5);
        // Shortest arc: -b is the same rotation.
        let nb = [-b[0], -b[1], -b[2], -b[3]];
        assert!(quat_angle_between(quat_slerp(a, nb, 0.5), quat_from_yaw(0.6)) < 1e-5);
        // Heading of yaw(0.7) * pitch(0.3) * roll(-0.2) is 0.7; its tilt has none.
        let q = quat_mul(
            quat_from_yaw(0.7),
            quat_mul(
                quat_from_axis_angle([0.0, 1.0, 0.0], 0.3),
                quat_from_axis_angle([1.0, 0.0, 0.0], -0.2),
            ),
        );
        assert!((heading(q) - 0.7).abs() < 1e-5);
        assert!(heading(tilt(q)).abs() < 1e-5);
        assert!(quat_angle_between(quat_mul(quat_from_yaw(0.7), tilt(q)), q) < 1e-5);
        // Body yaw rate 0.5 upright: heading rate 0.5. Pitched by 0.3 about y, a body z rate
        // w turns the heading at w / cos(0.3) (z-y-x Euler rates).
        assert!((heading_rate(quat_from_yaw(1.0), [0.0, 0.0, 0.5]) - 0.5).abs() < 1e-6);
        let p = quat_from_axis_angle([0.0, 1.0, 0.0], 0.3);
        let r = heading_rate(p, [0.0, 0.0, 0.5]);
        assert!((r - 0.5 / 0.3f32.cos()).abs() < 1e-5, "{r}");
    }

    #[test]
    fn reference_root_relative_to_the_robot() {
        let mut f = ReferenceFrames::new(1, 2, 1, 2);
        // Robot at (1, 0, 1) facing +y; the reference root 2 m ahead of it, 0.5 m to its left,
        // 0.1 m lower, turned 0.3 rad further left.
        let psi = std::f32::consts::FRAC_PI_2;
        f.row_mut(RefKey::RootPosW, 0)
            .copy_from_slice(&[0.5, 2.0, 0.9]);
        f.row_mut(RefKey::RootQuatW, 0)
            .copy_from_slice(&quat_from_yaw(psi + 0.3));
        let q = quat_mul(
            quat_from_yaw(psi),
            quat_from_axis_angle([0.0, 1.0, 0.0], 0.2),
        );
        let mut out = [0.0; 3];
        RelKey::RootPosRelH.compute(&f, 0, [1.0, 0.0, 1.0], q, false, &mut out);
        for (a, b) in out.iter().zip([2.0, 0.5, -0.1]) {
            assert!((a - b).abs() < 1e-5, "{out:?}");
        }
        let mut h = [0.0; 2];
        RelKey::HeadingRel.compute(&f, 0, [1.0, 0.0, 1.0], q, false, &mut h);
        assert!((h[0] - 0.3f32.sin()).abs() < 1e-5 && (h[1] - 0.3f32.cos()).abs() < 1e-5);
        // Across the +-pi seam the error is still the short way round.
        f.row_mut(RefKey::RootQuatW, 0)
            .copy_from_slice(&quat_from_yaw(-3.1));
        RelKey::HeadingRel.compute(&f, 0, [0.0; 3], quat_from_yaw(3.1), false, &mut h);
        let d = h[0].atan2(h[1]);
        assert!((d - (2.0 * std::f32::consts::PI - 6.2)).abs() < 1e-4, "{d}");
        // In the fixed-base stage the robot's base is the reference's.
        RelKey::RootPosRelH.compute(&f, 0, [1.0, 0.0, 1.0], q, true, &mut out);
        assert_eq!(out, [0.0; 3]);
        RelKey::HeadingRel.compute(&f, 0, [1.0, 0.0, 1.0], q, true, &mut h);
        assert_eq!(h, [0.0, 1.0]);
        // Mirrored: left becomes right, a left turn a right one.
        assert_eq!(RelKey::RootPosRelH.mirror()[1], (1, -1.0));
        assert_eq!(RelKey::HeadingRel.mirror(), vec![(0, -1.0), (1, 1.0)]);
    }
}
