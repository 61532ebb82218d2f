//! The joint PD actuator, split into an explicit and an implicit part.
//!
//! The law is `tau = clip(kp (q* - q) + kd (qd* - qd) + tau_ff, +-effort)`, evaluated from the
//! state at the start of each physics step and held over it (zero-order hold, as the dynamics
//! fixtures and MuJoCo's actuators do). With kd = 5 and the ~2e-4 kg m^2 joint-space inertia of a
//! humanoid wrist, an explicit damping term is unstable at 5 ms, so the `-kd qd` part is handed
//! to the engine as joint damping and integrated implicitly (`qd` of the step's end). The rest
//! is an explicit torque.
//!
//! Clipping: when the explicit estimate `kp e + kd (qd* - qd) + tau_ff` is within the limit the
//! implicit damping is used; the final torque `explicit - kd qd_end` may then exceed the limit
//! slightly (measured by the tests). When the estimate is saturated, the damping is switched
//! off for that step and exactly `+-effort` is applied, so a saturated joint never exceeds it.

/// One DoF's actuator command for one physics step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PdCommand {
    /// Torque applied explicitly over the step.
    pub explicit: f32,
    /// Joint damping integrated implicitly over the step.
    pub damping: f32,
}

/// Splits the PD law at state `(q, qd)` into explicit torque and implicit damping.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn command(
    kp: f32,
    kd: f32,
    effort: f32,
    q_target: f32,
    qd_target: f32,
    tau_ff: f32,
    q: f32,
    qd: f32,
) -> PdCommand {
    let explicit = kp * (q_target - q) + kd * qd_target + tau_ff;
    let estimate = explicit - kd * qd;
    if estimate.abs() <= effort {
        PdCommand {
            explicit,
            damping: kd,
        }
    } else {
        PdCommand {
            explicit: estimate.clamp(-effort, effort),
            damping: 0.0,
        }
    }
}

/// The torque the command actually applied, given the joint velocity at the step's end.
#[inline]
pub fn applied(cmd: PdCommand, qd_end: f32) -> f32 {
    cmd.explicit - cmd.damping * qd_end
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unsaturated_splits_the_law() {
        // kp 100 * 0.1 + kd 5 * (0 - 2) = 10 - 10 = 0 -> within the limit.
        let c = command(100.0, 5.0, 50.0, 0.1, 0.0, 0.0, 0.0, 2.0);
        assert_eq!(
            c,
            PdCommand {
                explicit: 10.0,
                damping: 5.0
            }
        );
        // Same velocity at the end: the full law.
        assert_eq!(applied(c, 2.0), 0.0);
    }

    #[test]
    fn saturated_applies_exactly_the_limit() {
        // 100 * 1 + 5 * 1 (feed-forward) - 5 * (-1) = 110 > 35.
        let c = command(100.0, 5.0, 35.0, 1.0, 0.0, 5.0, 0.0, -1.0);
        assert_eq!(
            c,
            PdCommand {
                explicit: 35.0,
                damping: 0.0
            }
        );
        assert_eq!(applied(c, 123.0), 35.0);
        let c = command(100.0, 5.0, 35.0, -1.0, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(applied(c, 0.0), -35.0);
    }
}
