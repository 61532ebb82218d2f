//! Reference signals (`gbc_core::reference::signals`) on trajectories with analytic answers, the
//! sagittal mirror, and the dataset files: roundtrip and bad input naming file and field.

use std::collections::BTreeMap;
use std::path::Path;

use gbc_core::math::{quat_from_axis_angle, quat_rotate};
use gbc_core::reference::signals::{
    GroundAlign, SignalOptions, Symmetry, Trajectory, clip_from_trajectory,
    clip_from_trajectory_with_info, contact_phase, debounce, mirror_clip,
};
use gbc_core::reference::{KEYS, Manifest, ReferenceClip, ReferenceDataset};
use gbc_core::robot::{RobotModel, load_urdf_str};

/// A biped-like test robot: a base box and two feet (boxes 0.2 x 0.1 x 0.04 m), each on a hip
/// roll (revolute about x, flips sign in the mirror) then prismatic x and z sliders, so a foot
/// path can be programmed directly.
const BIPED: &str = r#"<robot name="slider_biped">
  <link name="base">
    <inertial><mass value="10"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <collision><geometry><box size="0.3 0.3 0.2"/></geometry></collision>
  </link>
  SIDE_left
  SIDE_right
</robot>"#;

const SIDE: &str = r#"
  <link name="S_hip"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <link name="S_slider"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <link name="S_foot">
    <inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <collision><geometry><box size="0.2 0.1 0.04"/></geometry></collision>
  </link>
  <joint name="S_hip_roll_joint" type="revolute">
    <parent link="base"/><child link="S_hip"/><origin xyz="0 Y 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="100" velocity="10"/>
  </joint>
  <joint name="S_x_joint" type="prismatic">
    <parent link="S_hip"/><child link="S_slider"/><origin xyz="0 0 -0.5"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="100" velocity="10"/>
  </joint>
  <joint name="S_z_joint" type="prismatic">
    <parent link="S_slider"/><child link="S_foot"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="100" velocity="10"/>
  </joint>"#;

fn biped() -> RobotModel {
    let side = |s: &str, y: &str| SIDE.replace("S_", &format!("{s}_")).replace(" Y ", y);
    let text = BIPED
        .replace("SIDE_left", &side("left", " 0.1 "))
        .replace("SIDE_right", &side("right", " -0.1 "));
    load_urdf_str(&text, Path::new("."), Path::new("<slider_biped>")).unwrap()
}

fn link(m: &RobotModel, name: &str) -> usize {
    m.link_index(name).unwrap()
}

fn dof(m: &RobotModel, name: &str) -> usize {
    m.dof_index(name).unwrap()
}

fn feet(m: &RobotModel) -> Vec<usize> {
    vec![link(m, "left_foot"), link(m, "right_foot")]
}

/// The biped's symmetry built from names: left <-> right, hip rolls flip sign.
fn symmetry(m: &RobotModel) -> Symmetry {
    let swap = |s: &str| {
        if s.contains("left") {
            s.replace("left", "right")
        } else {
            s.replace("right", "left")
        }
    };
    let names = m.dof_names();
    let dof_mirror = names.iter().map(|n| dof(m, &swap(n))).collect::<Vec<_>>();
    let dof_sign = names
        .iter()
        .map(|n| if n.contains("roll") { -1.0 } else { 1.0 })
        .collect();
    let link_mirror = m.links.iter().map(|l| link(m, &swap(&l.name))).collect();
    Symmetry::new(dof_mirror, dof_sign, link_mirror).unwrap()
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

fn assert_rows(clip: &ReferenceClip, key: &str, tol: f32, want: impl Fn(usize) -> Vec<f32>) {
    for t in 0..clip.num_frames {
        let got = clip.frame(key, t).unwrap();
        let w = want(t);
        assert_eq!(got.len(), w.len(), "{key}");
        for (g, e) in got.iter().zip(&w) {
            assert!(
                close(*g, *e, tol),
                "{key} frame {t}: got {got:?}, want {w:?}"
            );
        }
    }
}

struct Traj {
    fps: f32,
    pos: Vec<[f32; 3]>,
    quat: Vec<[f32; 4]>,
    q: Vec<f32>,
}

impl Traj {
    fn view(&self) -> Trajectory<'_> {
        Trajectory {
            fps: self.fps,
            root_pos_w: &self.pos,
            root_quat_w: &self.quat,
            dof_pos: &self.q,
        }
    }
}

const OFF: SignalOptions = SignalOptions {
    contact_speed: 0.05,
    contact_height: 0.05,
    ground: GroundAlign::Off,
    contact_min_duration_s: 0.0,
    foot_lock: false,
    foot_lock_height: 0.02,
    foot_lock_band: 0.03,
    foot_lock_speed_band: 0.2,
    foot_ground: false,
    ground_height: 0.05,
    swing_clearance: 0.0,
    support_gap_s: 0.0,
    source: String::new(),
};

/// Walking in a straight line at 0.8 m/s while turning at a constant 0.5 rad/s yaw rate (the
/// root translation stays along world x: a crab walk), joints fixed.
#[test]
fn constant_yaw_rate_and_straight_line_velocities() {
    let m = biped();
    let (fps, n, v, w) = (50.0f32, 100, 0.8f32, 0.5f32);
    let dt = 1.0 / fps;
    let tr = Traj {
        fps,
        pos: (0..n).map(|t| [v * t as f32 * dt, 0.0, 1.0]).collect(),
        quat: (0..n)
            .map(|t| quat_from_axis_angle([0.0, 0.0, 1.0], w * t as f32 * dt))
            .collect(),
        q: vec![0.0; n * m.num_dofs()],
    };
    let clip = clip_from_trajectory(&m, &feet(&m), "turn", &tr.view(), &OFF).unwrap();
    assert_eq!(clip.num_frames, n);
    assert_rows(&clip, "root_lin_vel_w", 1e-4, |_| vec![v, 0.0, 0.0]);
    // Relative-rotation differences are exact for a constant rate, ends included.
    assert_rows(&clip, "root_ang_vel_w", 1e-4, |_| vec![0.0, 0.0, w]);
    assert_rows(&clip, "root_ang_vel_b", 1e-4, |_| vec![0.0, 0.0, w]);
    assert_rows(&clip, "root_lin_vel_b", 1e-4, |t| {
        let a = w * t as f32 * dt;
        vec![v * a.cos(), -v * a.sin(), 0.0]
    });
    assert_rows(&clip, "projected_gravity_b", 1e-6, |_| vec![0.0, 0.0, -1.0]);
    assert_rows(&clip, "root_height", 1e-6, |_| vec![1.0]);
    assert_rows(&clip, "dof_vel", 0.0, |_| vec![0.0; 6]);
    // A foot at body offset r moves with v + w x r; the central difference of the rotating
    // part carries the factor sin(w h) / (w h) with h = dt.
    let lf = link(&m, "left_foot");
    let r = [0.0f32, 0.1, -0.5];
    let sinc = (w * dt).sin() / (w * dt);
    for t in 1..n - 1 {
        let rw = quat_rotate(tr.quat[t], r);
        let e = [v - w * rw[1] * sinc, w * rw[0] * sinc, 0.0];
        let got = &clip.frame("link_lin_vel_w", t).unwrap()[lf * 3..lf * 3 + 3];
        for k in 0..3 {
            assert!(close(got[k], e[k], 1e-4), "frame {t}: {got:?} vs {e:?}");
        }
    }
    // Link positions in the root frame do not depend on the root motion.
    let first = clip.frame("link_pos_b", 0).unwrap().to_vec();
    assert_rows(&clip, "link_pos_b", 1e-5, |_| first.clone());
    assert!(close(
        clip.frame("link_pos_b", 7).unwrap()[lf * 3 + 1],
        0.1,
        1e-6
    ));
    assert!(close(
        clip.frame("link_pos_b", 7).unwrap()[lf * 3 + 2],
        -0.5,
        1e-6
    ));
}

#[test]
fn straight_line_link_velocities_and_joint_velocities() {
    let m = biped();
    let (fps, n) = (30.0f32, 40);
    let dt = 1.0 / fps;
    let nd = m.num_dofs();
    let (zl, a) = (dof(&m, "left_z_joint"), 0.2f32);
    let mut q = vec![0.0; n * nd];
    for t in 0..n {
        // q = a t^2: the central difference 2 a t is exact inside; the ends are one-sided.
        let s = t as f32 * dt;
        q[t * nd + zl] = a * s * s;
    }
    let tr = Traj {
        fps,
        pos: (0..n)
            .map(|t| [0.5 * t as f32 * dt, -0.3 * t as f32 * dt, 1.0])
            .collect(),
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q,
    };
    let clip = clip_from_trajectory(&m, &feet(&m), "line", &tr.view(), &OFF).unwrap();
    let nl = clip.num_links();
    let lf = link(&m, "left_foot");
    assert_rows(&clip, "dof_vel", 1e-4, |t| {
        let mut e = vec![0.0; nd];
        e[zl] = match t {
            0 => a * dt,
            t if t == n - 1 => a * (2.0 * t as f32 - 1.0) * dt,
            t => 2.0 * a * t as f32 * dt,
        };
        e
    });
    assert_rows(&clip, "link_lin_vel_w", 1e-4, |t| {
        let mut e: Vec<f32> = (0..nl).flat_map(|_| [0.5, -0.3, 0.0]).collect();
        e[lf * 3 + 2] = clip.frame("dof_vel", t).unwrap()[zl];
        e
    });
    // World link positions: root + body offset, the left foot lifted by q.
    let t = 13;
    let p = &clip.frame("link_pos_w", t).unwrap()[lf * 3..lf * 3 + 3];
    let s = t as f32 * dt;
    assert!(close(p[0], 0.5 * s, 1e-5) && close(p[1], -0.3 * s + 0.1, 1e-5));
    assert!(close(p[2], 0.5 + a * s * s, 1e-5), "{p:?}");
}

#[test]
fn projected_gravity_of_a_pitched_root() {
    let m = biped();
    let th = 0.3f32;
    let tr = Traj {
        fps: 50.0,
        pos: vec![[0.0, 0.0, 1.0]; 5],
        quat: vec![quat_from_axis_angle([0.0, 1.0, 0.0], th); 5],
        q: vec![0.0; 5 * m.num_dofs()],
    };
    let clip = clip_from_trajectory(&m, &feet(&m), "pitch", &tr.view(), &OFF).unwrap();
    assert_rows(&clip, "projected_gravity_b", 1e-6, |_| {
        vec![th.sin(), 0.0, -th.cos()]
    });
    assert_rows(&clip, "root_ang_vel_w", 1e-6, |_| vec![0.0; 3]);
}

/// Feet alternating 25 frames of stance and 25 of swing (lift 0.1 m, advance 0.5 m), right foot
/// half a cycle behind.
fn gait(m: &RobotModel, n: usize) -> Traj {
    let nd = m.num_dofs();
    let mut q = vec![0.0; n * nd];
    let foot = |t: usize| -> (f32, f32) {
        let (cycle, k) = (t / 50, t % 50);
        let x0 = 0.5 * cycle as f32;
        if k < 25 {
            (x0, 0.0)
        } else {
            let s = (k - 25) as f32 / 25.0;
            let pi = std::f32::consts::PI;
            (x0 + 0.25 * (1.0 - (pi * s).cos()), 0.1 * (pi * s).sin())
        }
    };
    for t in 0..n {
        let (x, z) = foot(t);
        q[t * nd + dof(m, "left_x_joint")] = x;
        q[t * nd + dof(m, "left_z_joint")] = z;
        let (x, z) = foot(t + 25);
        q[t * nd + dof(m, "right_x_joint")] = x;
        q[t * nd + dof(m, "right_z_joint")] = z;
    }
    Traj {
        fps: 50.0,
        pos: vec![[0.0, 0.0, 1.0]; n],
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q,
    }
}

#[test]
fn contacts_and_phase_of_a_synthetic_foot_path() {
    let m = biped();
    let n = 200;
    let tr = gait(&m, n);
    let opts = SignalOptions::default();
    let (clip, info) =
        clip_from_trajectory_with_info(&m, &feet(&m), "gait", &tr.view(), &opts).unwrap();
    // Hand-derived from the horizontal speed (central differences, forward at frame 0): the
    // stance frames 0..=24 of each cycle, plus the lift-off frame 25, whose differences span a
    // first swing step of 0.25 (1 - cos(pi / 25)) = 1.97 mm: 0.049 m/s, still below 0.05 (its
    // height is 0). The right foot's frame 0 is its lift-off frame differenced forward:
    // 0.098 m/s, no contact.
    let left = |t: usize| t % 50 <= 25;
    let right = |t: usize| (t + 25) % 50 <= 25 && t != 0;
    for t in 0..n {
        let c = clip.frame("feet_contact", t).unwrap();
        assert_eq!(c[0], f32::from(u8::from(left(t))), "left foot, frame {t}");
        assert_eq!(c[1], f32::from(u8::from(right(t))), "right foot, frame {t}");
    }
    assert_eq!(info.contact_frames, vec![4 * 26, 3 * 26 + 25]);
    // Left touch-downs at 50, 100, 150; right at 25, 75, 125, 175.
    assert_eq!(info.touchdowns, vec![3, 4]);
    let ph = |t: usize| clip.frame("feet_phase", t).unwrap().to_vec();
    let tol = 1e-5;
    assert!(close(ph(50)[0], 0.0, tol) && close(ph(50)[1], 1.0, tol));
    assert!(
        close(ph(75)[0], 0.0, tol) && close(ph(75)[1], -1.0, tol),
        "{:?}",
        ph(75)
    );
    // A quarter period after a touch-down: phase pi/2.
    assert!(close(
        ph(100 + 12)[0],
        (std::f32::consts::TAU * 12.0 / 50.0).sin(),
        tol
    ));
    // The right foot's touch-downs at 25 and 75: phase 0 there.
    assert!(close(ph(75)[2], 0.0, tol) && close(ph(75)[3], 1.0, tol));
    // Extrapolated before the first touch-down with the first period: frame 0 = 50 - 50.
    assert!(close(ph(0)[0], 0.0, 1e-4) && close(ph(0)[1], 1.0, 1e-4));
    // Ground alignment: feet at z 0.5 - 0.02 (box half height) in stance -> shift -0.48.
    assert!(
        close(info.ground_shift, -0.48, 1e-5),
        "{}",
        info.ground_shift
    );
    assert_rows(&clip, "root_height", 1e-5, |_| vec![0.52]);
}

#[test]
fn contact_debounce_fills_short_gaps_and_drops_blips() {
    let parse = |s: &str| s.chars().map(|c| c == '1').collect::<Vec<_>>();
    let mut c = parse("0011101100001000111111011");
    debounce(&mut c, 3);
    // The 1-frame gap inside the first stance is filled, the 1-frame blip dropped; the short
    // run at the end stays a contact after its gap is filled.
    assert_eq!(c, parse("0011111100000000111111111"));
    let mut c = parse("0110");
    debounce(&mut c, 3);
    assert_eq!(c, parse("0000"));
}

#[test]
fn contact_phase_without_a_period() {
    let (ph, td) = contact_phase(&[false, true, true, false]);
    assert_eq!(td, 1);
    assert_eq!(
        ph,
        vec![std::f32::consts::PI, 0.0, 0.0, std::f32::consts::PI]
    );
}

#[test]
fn ground_alignment_touches_with_the_lowest_corner() {
    let m = biped();
    let th = 0.1f32;
    let n = 6;
    let mut tr = Traj {
        fps: 50.0,
        pos: (0..n).map(|t| [0.0, 0.0, 2.0 + 0.01 * t as f32]).collect(),
        quat: vec![quat_from_axis_angle([0.0, 1.0, 0.0], th); n],
        q: vec![0.0; n * m.num_dofs()],
    };
    let opts = SignalOptions::default();
    let (clip, info) =
        clip_from_trajectory_with_info(&m, &feet(&m), "tilt", &tr.view(), &opts).unwrap();
    // Lowest box corner of a foot pitched by th: z_root - 0.5 cos - 0.1 sin - 0.02 cos, at the
    // lowest frame (0): after the shift it touches z = 0.
    let (s, c) = th.sin_cos();
    let h0 = 0.52 * c + 0.1 * s;
    assert!(close(clip.frame("root_height", 0).unwrap()[0], h0, 1e-5));
    assert!(close(info.ground_shift, h0 - 2.0, 1e-5));
    assert!(close(
        clip.frame("root_height", 5).unwrap()[0],
        h0 + 0.05,
        1e-5
    ));
    // Sinking feet are lifted out: a foot pushed 0.3 m down by its slider moves the whole clip.
    let nd = m.num_dofs();
    tr.q[3 * nd + dof(&m, "right_z_joint")] = -0.3;
    let (clip, _) =
        clip_from_trajectory_with_info(&m, &feet(&m), "tilt", &tr.view(), &opts).unwrap();
    let h3 = clip.frame("root_height", 3).unwrap()[0];
    assert!(close(h3, 0.82 * c + 0.1 * s, 1e-5), "{h3}");
    // All links: the base box (0.1 below the root) is higher than the feet, same answer.
    let all = SignalOptions {
        ground: GroundAlign::AllLinks,
        ..SignalOptions::default()
    };
    let clip2 = clip_from_trajectory(&m, &feet(&m), "tilt", &tr.view(), &all).unwrap();
    assert_eq!(
        clip.get("root_height").unwrap(),
        clip2.get("root_height").unwrap()
    );
}

/// Stance-foot locking: the root walks at 1.0 m/s while the planted left foot's slider pulls it
/// back at only 0.6 m/s (it slides forward at 0.4 m/s, too fast to be a contact), the right foot
/// is in the air. Locked, the left foot stands still, the root moves at the 0.6 m/s the planted
/// foot implies, the foot counts as a contact, and the slide is reported before and after.
#[test]
fn stance_foot_locking_stops_a_sliding_planted_foot() {
    let m = biped();
    let (fps, n) = (50.0f32, 60);
    let nd = m.num_dofs();
    let mut q = vec![0.0; n * nd];
    for t in 0..n {
        let time = t as f32 / fps;
        q[t * nd + dof(&m, "left_x_joint")] = -0.6 * time;
        q[t * nd + dof(&m, "right_z_joint")] = 0.2;
    }
    let tr = Traj {
        fps,
        // Lowest point of the left foot box exactly on the ground (0.5 leg + 0.02 half height).
        pos: (0..n).map(|t| [1.0 * t as f32 / fps, 0.0, 0.52]).collect(),
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q,
    };
    let lf = link(&m, "left_foot");
    let nl = m.links.len();
    let foot_x = |clip: &ReferenceClip, t: usize| clip.frame("link_pos_w", t).unwrap()[lf * 3];
    let (plain, info) =
        clip_from_trajectory_with_info(&m, &feet(&m), "slide", &tr.view(), &OFF).unwrap();
    assert!(close(
        foot_x(&plain, n - 1) - foot_x(&plain, 0),
        0.4 * (n - 1) as f32 / fps,
        1e-4
    ));
    assert!(close(info.stance_slide[0], 0.4, 1e-3) && info.stance_slide[1] == info.stance_slide[0]);
    assert_eq!(info.contact_frames[0], 0, "a sliding foot is no contact");

    let lock = SignalOptions {
        foot_lock: true,
        ..OFF
    };
    let (clip, info) =
        clip_from_trajectory_with_info(&m, &feet(&m), "slide", &tr.view(), &lock).unwrap();
    for t in 0..n {
        assert!(close(foot_x(&clip, t), foot_x(&clip, 0), 1e-5), "frame {t}");
    }
    assert_rows(&clip, "root_lin_vel_w", 1e-3, |_| vec![0.6, 0.0, 0.0]);
    assert!(
        close(info.stance_slide[0], 0.4, 1e-3),
        "{:?}",
        info.stance_slide
    );
    assert!(info.stance_slide[1] < 1e-4, "{:?}", info.stance_slide);
    assert_eq!(
        info.contact_frames[0], n,
        "the locked foot is a contact every frame"
    );
    assert_eq!(info.contact_frames[1], 0, "the lifted foot is not");
    // Joints and heights are untouched; every link moved by the same horizontal offset.
    assert_eq!(clip.get("dof_pos").unwrap(), plain.get("dof_pos").unwrap());
    for t in [0, n / 2, n - 1] {
        let (a, b) = (
            clip.frame("link_pos_w", t).unwrap(),
            plain.frame("link_pos_w", t).unwrap(),
        );
        let dx = a[0] - b[0];
        for l in 0..nl {
            assert!(close(a[l * 3] - b[l * 3], dx, 1e-5) && a[l * 3 + 2] == b[l * 3 + 2]);
        }
    }
}

/// Stance-foot grounding: the root bobs 4 mm (a retargeted idle stance), both feet planted, the
/// right foot 5 mm higher than the left. One alignment shift leaves the feet hovering up to
/// 13 mm; grounded, the root shift puts the left foot on the ground and leg planting the right
/// one, in every frame, and nothing sinks. A foot lifted 10 cm keeps its height.
#[test]
fn stance_foot_grounding_puts_the_planted_foot_on_the_ground() {
    let m = biped();
    let (fps, n) = (50.0f32, 100);
    let nd = m.num_dofs();
    // The foot boxes' bottom: 0.02 below each foot link origin (level feet).
    let sole = |clip: &ReferenceClip, t: usize, f: usize| {
        clip.frame("link_pos_w", t).unwrap()[f * 3 + 2] - 0.02
    };
    let lowest = |clip: &ReferenceClip, t: usize| {
        feet(&m)
            .iter()
            .map(|&f| sole(clip, t, f))
            .fold(f32::INFINITY, f32::min)
    };
    let bob = |t: usize| 0.004 * (1.0 + (t as f32 / fps * 3.0).sin());
    let mut q = vec![0.0; n * nd];
    for t in 0..n {
        q[t * nd + dof(&m, "right_z_joint")] = 0.005;
    }
    let tr = Traj {
        fps,
        pos: (0..n).map(|t| [0.0, 0.0, 0.52 + bob(t)]).collect(),
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q,
    };
    let aligned = SignalOptions {
        ground: GroundAlign::Feet,
        ..OFF
    };
    let plain = clip_from_trajectory(&m, &feet(&m), "bob", &tr.view(), &aligned).unwrap();
    let hover = (0..n).map(|t| lowest(&plain, t)).fold(0.0f32, f32::max);
    assert!(
        hover > 0.007,
        "one shift leaves the feet hovering ({hover})"
    );
    assert!(sole(&plain, 0, link(&m, "right_foot")) > 0.004);
    let grounded = SignalOptions {
        foot_ground: true,
        ..aligned.clone()
    };
    let clip = clip_from_trajectory(&m, &feet(&m), "bob", &tr.view(), &grounded).unwrap();
    let right = link(&m, "right_foot");
    for t in 0..n {
        assert!(
            lowest(&clip, t).abs() < 1e-5,
            "frame {t}: {}",
            lowest(&clip, t)
        );
        let r = sole(&clip, t, right);
        assert!(r.abs() < 1e-4, "frame {t}: right sole at {r}");
        let dz = clip.frame("dof_pos", t).unwrap()[dof(&m, "right_z_joint")];
        assert!(
            close(dz, 0.0, 1e-4),
            "frame {t}: the leg took the 5 mm ({dz})"
        );
    }
    for (t, h) in clip.get("root_height").unwrap().iter().enumerate() {
        assert!(
            close(*h, 0.52, 1e-5),
            "frame {t}: root at {h}, the bob is gone"
        );
    }
    assert_rows(&clip, "root_lin_vel_w", 1e-4, |_| vec![0.0, 0.0, 0.0]);

    // A foot 10 cm up (both legs shortened by lifting the root; no alignment shift needed):
    // beyond the ramp, nothing moves.
    let up = Traj {
        pos: (0..n).map(|t| [0.0, 0.0, 0.62 + bob(t)]).collect(),
        ..tr
    };
    let off_ground = SignalOptions {
        ground: GroundAlign::Off,
        ..OFF
    };
    let a = clip_from_trajectory(&m, &feet(&m), "up", &up.view(), &off_ground).unwrap();
    let b = clip_from_trajectory(
        &m,
        &feet(&m),
        "up",
        &up.view(),
        &SignalOptions {
            foot_ground: true,
            ..off_ground
        },
    )
    .unwrap();
    assert_eq!(a, b, "grounding needs ground alignment on the feet");
}

/// Root grounding reaches `ground_height`: the root rises 3 cm and stays there (both feet
/// 3 cm up, as G1's legs came out when standing up from a squat). With `ground_height` 5 cm
/// the second half is grounded like the first; at the planting height (2 cm) 1 cm is left.
#[test]
fn root_grounding_reaches_ground_height() {
    let m = biped();
    let (fps, n) = (50.0f32, 100);
    let lowest = |clip: &ReferenceClip, t: usize| {
        feet(&m)
            .iter()
            .map(|&f| clip.frame("link_pos_w", t).unwrap()[f * 3 + 2] - 0.02)
            .fold(f32::INFINITY, f32::min)
    };
    let rise = |t: usize| 0.03 * ((t as f32 - 40.0) / 20.0).clamp(0.0, 1.0);
    let tr = Traj {
        fps,
        pos: (0..n).map(|t| [0.0, 0.0, 0.52 + rise(t)]).collect(),
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q: vec![0.0; n * m.num_dofs()],
    };
    let opts = |ground_height: f32| SignalOptions {
        ground: GroundAlign::Feet,
        foot_ground: true,
        ground_height,
        ..OFF
    };
    let high = clip_from_trajectory(&m, &feet(&m), "rise", &tr.view(), &opts(0.05)).unwrap();
    let root = |c: &ReferenceClip, t: usize| c.get("root_height").unwrap()[t];
    for t in 0..n {
        assert!(
            lowest(&high, t).abs() < 1e-5,
            "frame {t}: {}",
            lowest(&high, t)
        );
        assert!(
            close(root(&high, t), 0.52, 1e-5),
            "frame {t}: {}",
            root(&high, t)
        );
    }
    // At 2 cm the root takes (0.02 + 0.03 - 0.03) / 0.03 = 2/3 of the 3 cm; leg planting has
    // to stretch the legs for the rest.
    let low = clip_from_trajectory(&m, &feet(&m), "rise", &tr.view(), &opts(0.02)).unwrap();
    assert!(
        close(root(&low, n - 1), 0.53, 1e-4),
        "{}",
        root(&low, n - 1)
    );
}

#[test]
fn mirror_twice_is_the_original_and_matches_the_mirrored_trajectory() {
    let m = biped();
    let sym = symmetry(&m);
    let n = 120;
    let mut tr = gait(&m, n);
    let nd = m.num_dofs();
    let roll = dof(&m, "left_hip_roll_joint");
    for t in 0..n {
        let s = t as f32 / 50.0;
        tr.pos[t] = [0.6 * s, 0.2 * s, 1.0 + 0.02 * (3.0 * s).sin()];
        let yaw = quat_from_axis_angle([0.0, 0.0, 1.0], 0.4 * s);
        let lean = quat_from_axis_angle([1.0, 0.0, 0.0], 0.1 * (2.0 * s).sin());
        tr.quat[t] = gbc_core::math::quat_mul(yaw, lean);
        tr.q[t * nd + roll] = 0.2 * (4.0 * s).sin();
    }
    let opts = SignalOptions::default();
    let mut clip = clip_from_trajectory(&m, &feet(&m), "walk", &tr.view(), &opts).unwrap();
    clip.cycle = Some([3, 90]);
    let mir = mirror_clip(&clip, &sym).unwrap();
    assert_eq!(mir.name, "walk_mirror");
    assert_eq!(mir.mirror_of.as_deref(), Some("walk"));
    assert_ne!(mir.data, clip.data);
    assert_eq!(mirror_clip(&mir, &sym).unwrap(), clip);

    // The mirror of the signals equals the signals of the mirrored trajectory.
    let mut tm = Traj {
        fps: tr.fps,
        pos: tr.pos.iter().map(|p| [p[0], -p[1], p[2]]).collect(),
        quat: tr.quat.iter().map(|q| [q[0], -q[1], q[2], -q[3]]).collect(),
        q: vec![0.0; n * nd],
    };
    for t in 0..n {
        for i in 0..nd {
            tm.q[t * nd + sym.dof_mirror[i]] = sym.dof_sign[i] * tr.q[t * nd + i];
        }
    }
    let direct = clip_from_trajectory(&m, &feet(&m), "walk_mirror", &tm.view(), &opts).unwrap();
    for spec in KEYS {
        let (a, b) = (mir.get(spec.name).unwrap(), direct.get(spec.name).unwrap());
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "{}: mirrored differs by {worst}", spec.name);
    }
}

#[test]
fn bad_trajectories_name_the_field() {
    let m = biped();
    let mut tr = gait(&m, 10);
    tr.q[5 * m.num_dofs() + 2] = f32::NAN;
    let e = clip_from_trajectory(&m, &feet(&m), "nan", &tr.view(), &OFF).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("`nan`") && msg.contains("dof_pos") && msg.contains("frame 5"),
        "{msg}"
    );
    let mut tr = gait(&m, 10);
    tr.quat.pop();
    let e = clip_from_trajectory(&m, &feet(&m), "short", &tr.view(), &OFF).unwrap_err();
    assert!(e.to_string().contains("root_quat_w"), "{e}");
    let tr = gait(&m, 1);
    let e = clip_from_trajectory(&m, &feet(&m), "one", &tr.view(), &OFF).unwrap_err();
    assert!(e.to_string().contains("at least 2 frames"), "{e}");
    let bad = Symmetry::new(vec![1, 1], vec![1.0, 1.0], vec![0]).unwrap_err();
    assert!(bad.to_string().contains("dof_mirror"), "{bad}");
}

// ---------------------------------------------------------------------------------------------
// Dataset files

fn sample_clips(m: &RobotModel) -> Vec<ReferenceClip> {
    let sym = symmetry(m);
    let opts = SignalOptions {
        source: "synthetic gait".into(),
        ..SignalOptions::default()
    };
    let mut a = clip_from_trajectory(m, &feet(m), "gait_a", &gait(m, 80).view(), &opts).unwrap();
    a.cycle = Some([1, 51]);
    let b = clip_from_trajectory(m, &feet(m), "gait_b", &gait(m, 33).view(), &opts).unwrap();
    let c = mirror_clip(&a, &sym).unwrap();
    vec![a, b, c]
}

fn write_dataset(dir: &Path, clips: &[ReferenceClip]) -> Manifest {
    let c0 = &clips[0];
    let mut man = Manifest::new(
        "slider_biped",
        c0.fps,
        c0.dof_names.clone(),
        c0.link_names.clone(),
        c0.feet.clone(),
    );
    for c in clips {
        let file = format!("{}.safetensors", c.name);
        c.save(&dir.join(&file)).unwrap();
        man.clips
            .push(Manifest::entry(c, &file, Some("ab".repeat(32))));
    }
    man.pipeline = serde_json::json!({"filter": "none"});
    man.save(dir).unwrap();
    man
}

#[test]
fn dataset_roundtrip() {
    let m = biped();
    let clips = sample_clips(&m);
    let dir = tempfile::tempdir().unwrap();
    let man = write_dataset(dir.path(), &clips);
    let ds = ReferenceDataset::load(dir.path()).unwrap();
    assert_eq!(ds.manifest, man);
    assert_eq!(ds.clips, clips);
    assert_eq!(ds.manifest.clips[0].cycle, Some([1, 51]));
    assert_eq!(ds.manifest.clips[2].mirror_of.as_deref(), Some("gait_a"));
    assert_eq!(
        ds.manifest.keys["link_pos_w"].shape,
        ["frames", "links", "3"]
    );
}

/// Re-serializes a clip's file with `edit` applied to its tensors (name, shape, values), keeping
/// the metadata: how a broken writer or a foreign tool could produce a bad file.
fn rewrite(bytes: &[u8], edit: impl Fn(&str, &mut Vec<usize>, &mut Vec<f32>)) -> Vec<u8> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let meta = header.metadata().clone();
    let mut tensors: BTreeMap<String, (Vec<usize>, Vec<u8>)> = BTreeMap::new();
    for (name, view) in st.tensors() {
        let mut shape = view.shape().to_vec();
        let mut v: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        edit(&name, &mut shape, &mut v);
        let b = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        tensors.insert(name, (shape, b));
    }
    let views: Vec<_> = tensors
        .iter()
        .map(|(n, (s, b))| {
            let v = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                .unwrap();
            (n.clone(), v)
        })
        .collect();
    safetensors::serialize(views, meta).unwrap()
}

#[test]
fn bad_dataset_files_name_file_and_field() {
    let m = biped();
    let clips = sample_clips(&m);
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &clips);
    let file = dir.path().join("gait_b.safetensors");
    let good = std::fs::read(&file).unwrap();
    let expect = |bytes: &[u8], field: &str| {
        std::fs::write(&file, bytes).unwrap();
        let msg = ReferenceDataset::load(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("gait_b.safetensors"), "no file in `{msg}`");
        assert!(msg.contains(field), "no `{field}` in `{msg}`");
    };
    // Truncated: the header promises more bytes than there are.
    expect(&good[..good.len() / 2], "header");
    // Wrong shape with the right number of values.
    let nd = m.num_dofs();
    expect(
        &rewrite(&good, |k, s, _| {
            if k == "dof_pos" {
                *s = vec![s[0], 1, nd];
            }
        }),
        "dof_pos",
    );
    // A NaN inside.
    expect(
        &rewrite(&good, |k, _, v| {
            if k == "dof_vel" {
                v[7] = f32::NAN;
            }
        }),
        "dof_vel",
    );
    // A key missing.
    let no_phase = {
        let st = safetensors::SafeTensors::deserialize(&good).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&good).unwrap();
        let views: Vec<_> = st
            .tensors()
            .into_iter()
            .filter(|(n, _)| n != "feet_phase")
            .collect();
        safetensors::serialize(views, header.metadata().clone()).unwrap()
    };
    expect(&no_phase, "feet_phase");
    // A clip of another robot layout than the manifest's.
    std::fs::write(&file, &good).unwrap();
    let mut other = clips[1].clone();
    other.dof_names[0] = "renamed_joint".into();
    other.save(&file).unwrap();
    expect(&std::fs::read(&file).unwrap(), "dof_names");
    // The manifest itself: a typo'd field is named.
    std::fs::write(&file, &good).unwrap();
    let man_path = dir.path().join("manifest.json");
    let text = std::fs::read_to_string(&man_path).unwrap();
    std::fs::write(&man_path, text.replacen("\"fps\"", "\"fsp\"", 1)).unwrap();
    let msg = ReferenceDataset::load(dir.path()).unwrap_err().to_string();
    assert!(
        msg.contains("manifest.json") && msg.contains("fsp"),
        "{msg}"
    );
}

// ---------------------------------------------------------------------------------------------
// The real H1-2

fn h1_2() -> gbc_core::robot::Robot {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/h1_2/robot.toml"
    );
    gbc_core::robot::load_robot(Path::new(p)).unwrap()
}

/// robot.toml's `default_root_height` is where the default pose's feet touch the ground: ground
/// alignment of a standing clip must (almost) not move it.
#[test]
fn h1_2_default_stance_is_already_ground_aligned() {
    let r = h1_2();
    let n = 5;
    let h = r.resolved.default_root_height as f32;
    let q0: Vec<f32> = r.resolved.q0.iter().map(|&v| v as f32).collect();
    let tr = Traj {
        fps: 50.0,
        pos: vec![[0.0, 0.0, h]; n],
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q: q0.repeat(n),
    };
    let (clip, info) = clip_from_trajectory_with_info(
        &r.model,
        &r.resolved.feet,
        "stand",
        &tr.view(),
        &SignalOptions::default(),
    )
    .unwrap();
    assert!(
        info.ground_shift.abs() < 1e-3,
        "shift {}",
        info.ground_shift
    );
    // Standing still on the ground: both feet in contact all the time, no touch-down.
    assert_rows(&clip, "feet_contact", 0.0, |_| vec![1.0, 1.0]);
    assert_eq!(info.touchdowns, vec![0, 0]);
}

/// On the real robot's symmetry map, the mirrored clip is the clip of the mirrored motion
/// (FK of mirrored joints and root), so link poses and velocities mirror consistently.
#[test]
fn h1_2_mirror_matches_fk_of_the_mirrored_motion() {
    let r = h1_2();
    let sym = Symmetry::from_resolved(&r.resolved).unwrap();
    let m = &r.model;
    let (n, nd) = (40, m.num_dofs());
    let h = r.resolved.default_root_height as f32;
    let mut tr = Traj {
        fps: 50.0,
        pos: vec![],
        quat: vec![],
        q: vec![0.0; n * nd],
    };
    for t in 0..n {
        let s = t as f32 / 50.0;
        tr.pos.push([0.5 * s, 0.1 * s, h + 0.02 * (5.0 * s).sin()]);
        tr.quat.push(gbc_core::math::quat_mul(
            quat_from_axis_angle([0.0, 0.0, 1.0], 0.3 * s),
            quat_from_axis_angle([1.0, 0.0, 0.0], 0.05 * (3.0 * s).sin()),
        ));
        for d in 0..nd {
            // Different motion per joint, left and right unlike: the mirror must swap them.
            tr.q[t * nd + d] = r.resolved.q0[d] as f32 + 0.2 * ((1.0 + 0.37 * d as f32) * s).sin();
        }
    }
    // Links placed symmetrically by the URDF: at the zero pose the partner sits at the mirror
    // image. Sensor frames off the centre plane (the IMU) have no mirror image on the robot.
    let zero = gbc_core::kinematics::fk::forward_f64(m, None, &vec![0.0; nd]).unwrap();
    let symmetric: Vec<usize> = (0..m.links.len())
        .filter(|&l| {
            let (p, q) = (zero[l].translation, zero[sym.link_mirror[l]].translation);
            (p.x - q.x).abs() + (p.y + q.y).abs() + (p.z - q.z).abs() < 1e-6
        })
        .collect();
    for (l, link) in m.links.iter().enumerate() {
        let actuated = link.parent_joint.is_some_and(|j| m.joints[j].dof.is_some());
        assert!(
            !actuated || symmetric.contains(&l),
            "{} is not symmetric",
            link.name
        );
    }
    let opts = SignalOptions::default();
    let clip = clip_from_trajectory(m, &r.resolved.feet, "h", &tr.view(), &opts).unwrap();
    let mir = mirror_clip(&clip, &sym).unwrap();
    assert_eq!(mirror_clip(&mir, &sym).unwrap(), clip);
    let mut tm = Traj {
        fps: tr.fps,
        pos: tr.pos.iter().map(|p| [p[0], -p[1], p[2]]).collect(),
        quat: tr.quat.iter().map(|q| [q[0], -q[1], q[2], -q[3]]).collect(),
        q: vec![0.0; n * nd],
    };
    for t in 0..n {
        for i in 0..nd {
            tm.q[t * nd + sym.dof_mirror[i]] = sym.dof_sign[i] * tr.q[t * nd + i];
        }
    }
    let direct = clip_from_trajectory(m, &r.resolved.feet, "h_mirror", &tm.view(), &opts).unwrap();
    for key in [
        "link_pos_w",
        "link_pos_b",
        "link_lin_vel_w",
        "root_ang_vel_b",
        "dof_vel",
    ] {
        let (a, b) = (mir.get(key).unwrap(), direct.get(key).unwrap());
        let w = a.len() / n;
        let per_link = w == 3 * m.links.len();
        let worst = (0..a.len())
            .filter(|i| !per_link || symmetric.contains(&(i % w / 3)))
            .map(|i| (a[i] - b[i]).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-3, "{key}: mirrored differs by {worst}");
    }
    let (a, b) = (
        mir.get("link_quat_w").unwrap(),
        direct.get("link_quat_w").unwrap(),
    );
    for (i, (qa, qb)) in a.chunks_exact(4).zip(b.chunks_exact(4)).enumerate() {
        if !symmetric.contains(&(i % m.links.len())) {
            continue;
        }
        let d = gbc_core::math::quat_angle_between(
            [qa[0], qa[1], qa[2], qa[3]],
            [qb[0], qb[1], qb[2], qb[3]],
        );
        assert!(
            d < 1e-3,
            "link quaternion {i} ({}) differs by {d} rad",
            i % clip.num_links()
        );
    }
}

/// A swing foot sliding 3 mm above the ground at 0.3 m/s (labelled swing: too fast) while the
/// other stands: with `swing_clearance` 1 cm its leg lifts it to 1 cm in every frame and its
/// path along x is kept; the standing foot, the root and the labels do not change.
#[test]
fn swing_clearance_lifts_a_skimming_swing_foot() {
    let m = biped();
    let (fps, n) = (50.0f32, 100);
    let nd = m.num_dofs();
    let (rx, rz) = (dof(&m, "right_x_joint"), dof(&m, "right_z_joint"));
    let mut q = vec![0.0; n * nd];
    for t in 0..n {
        q[t * nd + rx] = 0.3 * t as f32 / fps - 0.3;
        q[t * nd + rz] = 0.003;
    }
    let tr = Traj {
        fps,
        pos: vec![[0.0, 0.0, 0.52]; n],
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q,
    };
    let base = SignalOptions {
        ground: GroundAlign::Feet,
        foot_ground: true,
        ..OFF
    };
    let sole = |clip: &ReferenceClip, t: usize, f: &str| {
        let l = link(&m, f);
        clip.frame("link_pos_w", t).unwrap()[l * 3 + 2] - 0.02
    };
    let plain = clip_from_trajectory(&m, &feet(&m), "skim", &tr.view(), &base).unwrap();
    let cleared = clip_from_trajectory(
        &m,
        &feet(&m),
        "skim",
        &tr.view(),
        &SignalOptions {
            swing_clearance: 0.01,
            ..base.clone()
        },
    )
    .unwrap();
    let r = link(&m, "right_foot");
    for t in 0..n {
        assert!(
            close(sole(&plain, t, "right_foot"), 0.003, 1e-5),
            "frame {t}"
        );
        let h = sole(&cleared, t, "right_foot");
        assert!(close(h, 0.01, 2e-4), "frame {t}: right sole at {h}");
        assert!(
            close(sole(&cleared, t, "left_foot"), 0.0, 1e-5),
            "frame {t}"
        );
        let (x0, x1) = (
            plain.frame("link_pos_w", t).unwrap()[r * 3],
            cleared.frame("link_pos_w", t).unwrap()[r * 3],
        );
        assert!(close(x0, x1, 1e-4), "frame {t}: x {x0} -> {x1}");
    }
    assert_eq!(
        plain.get("feet_contact").unwrap(),
        cleared.get("feet_contact").unwrap()
    );
    assert_eq!(
        plain.get("root_pos_w").unwrap(),
        cleared.get("root_pos_w").unwrap()
    );
    let c = cleared.get("feet_contact").unwrap();
    assert!((0..n).all(|t| c[t * 2] == 1.0 && c[t * 2 + 1] == 0.0));
}

/// Walking's double support lost to retargeting: the left foot carries until frame 30, then
/// lifts and moves on (a rolling origin, too fast to plant) while the right foot is still
/// swinging, 3 mm up and cleared to 1 cm, and lands only at frame 40. Without support
/// continuity no foot touches the ground in between; with it the left foot stays on the ground
/// until the right lands, is labelled stance there, and is released over 0.1 s. A root that
/// falls ballistically is flight and stays untouched.
#[test]
fn support_continuity_keeps_a_foot_on_the_ground_unless_the_root_flies() {
    let m = biped();
    let (fps, n) = (50.0f32, 80);
    let nd = m.num_dofs();
    let (lx, lz) = (dof(&m, "left_x_joint"), dof(&m, "left_z_joint"));
    let (rx, rz) = (dof(&m, "right_x_joint"), dof(&m, "right_z_joint"));
    let mut q = vec![0.0; n * nd];
    for t in 0..n {
        let s = t as f32 / fps;
        let after = |t0: usize| (t as f32 - t0 as f32).max(0.0) / fps;
        q[t * nd + lx] = 0.2 * after(30);
        q[t * nd + lz] = (0.25 * after(30)).min(0.05);
        q[t * nd + rx] = 0.3 * s.min(40.0 / fps) - 0.3;
        q[t * nd + rz] = if t < 40 { 0.003 } else { 0.0 };
    }
    let level = Traj {
        fps,
        pos: vec![[0.0, 0.0, 0.52]; n],
        quat: vec![[1.0, 0.0, 0.0, 0.0]; n],
        q,
    };
    let opts = |gap: f32| SignalOptions {
        ground: GroundAlign::Feet,
        foot_ground: true,
        contact_height: 0.005,
        swing_clearance: 0.01,
        support_gap_s: gap,
        ..OFF
    };
    let soles = |clip: &ReferenceClip, t: usize| {
        let z = |f: &str| clip.frame("link_pos_w", t).unwrap()[link(&m, f) * 3 + 2] - 0.02;
        (z("left_foot"), z("right_foot"))
    };
    let lowest = |clip: &ReferenceClip, t: usize| {
        let (l, r) = soles(clip, t);
        l.min(r)
    };
    let plain = clip_from_trajectory(&m, &feet(&m), "gap", &level.view(), &opts(0.0)).unwrap();
    let air: Vec<usize> = (0..n).filter(|&t| lowest(&plain, t) > 0.005).collect();
    assert!(
        air.len() >= 6 && air.iter().all(|t| (30..40).contains(t)),
        "air frames without support continuity: {air:?}"
    );
    let kept = clip_from_trajectory(&m, &feet(&m), "gap", &level.view(), &opts(0.3)).unwrap();
    let c = kept.get("feet_contact").unwrap();
    for t in 0..n {
        let h = lowest(&kept, t);
        assert!(h.abs() < 1e-3, "frame {t}: lowest sole at {h}");
    }
    for &t in &air {
        let (l, _) = soles(&kept, t);
        assert!(
            l.abs() < 1e-3 && c[t * 2] == 1.0,
            "frame {t}: left sole {l}"
        );
    }
    // Released over 0.1 s (5 frames): back on its path by frame 45, rising in between.
    for t in 45..n {
        assert!(
            close(soles(&kept, t).0, soles(&plain, t).0, 1e-4),
            "frame {t}"
        );
    }
    for t in 40..45 {
        assert!(soles(&kept, t + 1).0 > soles(&kept, t).0, "frame {t}");
    }

    // A root in free fall from frame 30 to 44 (gravity's parabola, 0.28 s, 9.6 cm high): a
    // hop, which stays.
    let mut flying = Traj {
        pos: level.pos.clone(),
        ..level
    };
    for (t, p) in flying.pos.iter_mut().enumerate() {
        let tau = (t as f32 - 30.0) / fps;
        if (30..=44).contains(&t) {
            p[2] += 0.5 * 9.81 * tau * (0.28 - tau);
        }
    }
    let a = clip_from_trajectory(&m, &feet(&m), "fly", &flying.view(), &opts(0.0)).unwrap();
    let b = clip_from_trajectory(&m, &feet(&m), "fly", &flying.view(), &opts(0.3)).unwrap();
    assert_eq!(a.get("link_pos_w").unwrap(), b.get("link_pos_w").unwrap());
    assert_eq!(
        a.get("feet_contact").unwrap(),
        b.get("feet_contact").unwrap()
    );
}
