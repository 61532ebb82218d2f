//! A control step allocates nothing once the managers are built (counting global allocator).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use gbc_core::components::Components;
use gbc_core::physics::{DofDrive, PhysicsBackend, PhysicsOptions, RobotStateBatch};
use gbc_core::robot::RobotModel;
use gbc_managers::{Managers, ManagersCfg, TermRegistry, testing};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Joints jump to their targets; envs fall over in turn so resets happen every few steps.
struct Toy {
    options: PhysicsOptions,
    t: usize,
}

impl PhysicsBackend for Toy {
    fn build(
        _: &RobotModel,
        _: &[DofDrive],
        _: &PhysicsOptions,
        _: usize,
    ) -> gbc_core::Result<Self> {
        unreachable!()
    }
    fn num_worlds(&self) -> usize {
        16
    }
    fn num_dofs(&self) -> usize {
        2
    }
    fn num_links(&self) -> usize {
        3
    }
    fn options(&self) -> &PhysicsOptions {
        &self.options
    }
    fn new_components(&self) -> Components {
        Components::new(16, 2, 3, vec![1, 2])
    }
    fn step(&mut self, c: &mut Components) {
        self.t += 1;
        c.joints.pos.copy_from_slice(&c.targets.pos);
        let e = self.t % 16;
        c.root.pos_w[3 * e + 2] = 0.1;
        for (k, f) in c.contacts.foot_contact.iter_mut().enumerate() {
            *f = (k + self.t).is_multiple_of(3) as u8;
        }
    }
    fn reset_worlds(
        &mut self,
        ids: &[usize],
        s: &RobotStateBatch,
        c: &mut Components,
    ) -> gbc_core::Result<()> {
        for (k, &e) in ids.iter().enumerate() {
            c.root.pos_w[3 * e..3 * e + 3].copy_from_slice(&s.root_pos[3 * k..3 * k + 3]);
        }
        Ok(())
    }
    fn write_outputs(&self, _: &mut Components) {}
}

#[test]
fn step_does_not_allocate() {
    let text = gbc_managers::config::EXAMPLE.replace("\"pelvis\"", "\"base\"")
        + r#"
[[rewards]]
term = "feet_air_time"
weight = 1.0
params = { threshold = 0.4 }
[[rewards]]
term = "joint_acc_l2"
weight = -1e-7
[[terminations]]
term = "base_height_below"
params = { min_height = 0.3 }
[[events]]
term = "randomize_friction"
mode = "reset"
params = { range = [0.5, 1.5] }
[observations.critic]
[[observations.critic.terms]]
term = "joint_pos_rel"
history_length = 3
[[observations.critic.terms]]
term = "last_action"
noise = { kind = "gaussian", std = 0.01 }
[[observations.critic.terms]]
term = "reference_key"
params = { key = "link_pos_b", links = ["l1"] }
[[rewards]]
term = "track_joint_pos_exp"
weight = 1.0
params = { std = 0.5 }
[[rewards]]
term = "track_link_pos_exp"
weight = 1.0
params = { std = 0.5 }
[[rewards]]
term = "deviation_rate_l2"
weight = -0.01
params = { key = "dof_vel" }
[[rewards]]
term = "feet_contact_match"
weight = 0.1
[[terminations]]
term = "reference_deviation"
params = { max_height_error = 0.5 }
"#;
    let cfg: ManagersCfg = gbc_core::config::parse_toml(&text, Path::new("env.toml")).unwrap();
    let reg = TermRegistry::with_builtins();
    let m = Managers::build(
        &cfg,
        &reg,
        testing::robot(2, 3),
        16,
        0.02,
        1,
        Path::new("env.toml"),
    )
    .unwrap();
    let robot = testing::robot(2, 3);
    let clip = testing::reference_clip(&robot, "c", 50.0, 40, Some([5, 30]), &|k, _, t, row| {
        if k == gbc_managers::reference::RefKey::DofPos {
            row.fill(t.sin());
        }
        if k == gbc_managers::reference::RefKey::RootHeight {
            row[0] = 1.0;
        }
    });
    let mut m = m
        .with_reference(testing::reference_dataset(&robot, vec![clip]))
        .unwrap();
    let mut p = Toy {
        options: PhysicsOptions::default(),
        t: 0,
    };
    let mut c = p.new_components();
    m.reset_all(&mut p, &mut c).unwrap();
    let actions = vec![0.3; 32];
    // Warm-up grows the reset-state buffers to their largest size (all envs reset at once).
    for _ in 0..50 {
        m.step(&actions, &mut p, &mut c).unwrap();
    }
    let before = ALLOCS.load(Ordering::Relaxed);
    let mut resets = 0;
    for _ in 0..200 {
        m.step(&actions, &mut p, &mut c).unwrap();
        resets += m.reset_ids().len();
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    assert!(resets > 100, "the run must exercise resets ({resets})");
    assert_eq!(after - before, 0, "allocations during 200 steps");
}
