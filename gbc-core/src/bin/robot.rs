//! `robot`: inspect a URDF the way GBC reads it.
//!
//! ```text
//! robot info PATH.urdf [--no-meshes]          # JSON: links, joints, DoF order, mass
//! robot fk PATH.urdf --joints JOINTS.json     # JSON: every link pose, root at the origin
//! robot export-mjcf PATH.urdf -o OUT.xml [--robot-toml robot.toml] [--fixed-base] [--no-ground]
//! ```
//!
//! `export-mjcf` writes an MJCF model (bodies, joints with limits, inertials, primitive and
//! convex-hull mesh geoms, a ground plane; with `--robot-toml` also the PD actuators of its
//! gains) that MuJoCo's own viewer opens: `python -m mujoco.viewer --mjcf OUT.xml`.
//!
//! Errors go to stderr with exit code 1.

use clap::{Parser, Subcommand};
use gbc_core::error::{CoreError, Result};
use gbc_core::kinematics::fk::forward_f64;
use gbc_core::robot::mjcf::{MjcfBase, MjcfOptions, to_mjcf};
use gbc_core::robot::{JointKind, MeshFallback, RobotModel, UrdfOptions, load_urdf_with};
use serde_json::{Map, Value, json};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "robot", about = "Inspect a robot model (URDF) as GBC reads it")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the kinematic tree, actuated-joint order, limits and total mass as JSON.
    Info {
        urdf: PathBuf,
        /// Do not read collision meshes (faster; mesh collisions are left out).
        #[arg(long)]
        no_meshes: bool,
        /// Drop collision meshes that cannot be read instead of failing.
        #[arg(long)]
        skip_bad_meshes: bool,
    },
    /// Forward kinematics (f64) of one configuration, root link fixed at the origin.
    Fk {
        urdf: PathBuf,
        /// JSON object `{"joint_name": position, ...}`; joints not named are 0.
        #[arg(long)]
        joints: Option<PathBuf>,
    },
    /// Write the model as MJCF for MuJoCo (and its viewer).
    ExportMjcf {
        urdf: PathBuf,
        /// Output MJCF file.
        #[arg(short, long)]
        output: PathBuf,
        /// A robot.toml describing this URDF: its PD gains become position actuators.
        #[arg(long)]
        robot_toml: Option<PathBuf>,
        /// Weld the root at the origin instead of a free joint.
        #[arg(long)]
        fixed_base: bool,
        /// Leave out the ground plane.
        #[arg(long)]
        no_ground: bool,
    },
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    match run(cli) {
        Ok(text) => {
            println!("{text}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(cli: Cli) -> Result<String> {
    let value = match cli.command {
        Command::Info {
            urdf,
            no_meshes,
            skip_bad_meshes,
        } => {
            let opts = UrdfOptions {
                load_meshes: !no_meshes,
                mesh_fallback: if skip_bad_meshes {
                    MeshFallback::Skip
                } else {
                    MeshFallback::Error
                },
            };
            info(&load_urdf_with(&urdf, &opts)?)
        }
        Command::Fk { urdf, joints } => {
            let model = load_urdf_with(&urdf, &UrdfOptions::kinematics_only())?;
            let q = match joints {
                Some(p) => read_joints(&model, &p)?,
                None => vec![0.0; model.num_dofs()],
            };
            fk(&model, &q)?
        }
        Command::ExportMjcf {
            urdf,
            output,
            robot_toml,
            fixed_base,
            no_ground,
        } => export_mjcf(&urdf, &output, robot_toml.as_deref(), fixed_base, no_ground)?,
    };
    serde_json::to_string_pretty(&value).map_err(|e| CoreError::Invalid {
        context: "JSON output".to_string(),
        message: e.to_string(),
    })
}

/// JSON has no infinity: an absent limit is written as `null`.
fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn kind_name(k: JointKind) -> &'static str {
    match k {
        JointKind::Revolute => "revolute",
        JointKind::Continuous => "continuous",
        JointKind::Prismatic => "prismatic",
        JointKind::Fixed => "fixed",
    }
}

fn info(m: &RobotModel) -> Value {
    let links: Vec<Value> = m
        .links
        .iter()
        .enumerate()
        .map(|(i, l)| {
            json!({
                "name": l.name,
                "parent": m.parent_link(i).map(|p| m.links[p].name.clone()),
                "mass": l.inertial.mass,
                "collisions": l.collisions.len(),
            })
        })
        .collect();
    let joints: Vec<Value> = m
        .joints
        .iter()
        .map(|j| {
            json!({
                "name": j.name,
                "type": kind_name(j.kind),
                "parent": m.links[j.parent].name,
                "child": m.links[j.child].name,
                "axis": j.axis.to_array(),
                "limits": {
                    "lower": num(j.limits.lower),
                    "upper": num(j.limits.upper),
                    "velocity": num(j.limits.velocity),
                    "effort": num(j.limits.effort),
                },
                "dof": j.dof,
            })
        })
        .collect();
    json!({
        "name": m.name,
        "source": m.source.display().to_string(),
        "root": m.links[0].name,
        "dof": m.num_dofs(),
        "actuated_joints": m.dof_names(),
        "total_mass": m.total_mass(),
        "links": links,
        "joints": joints,
    })
}

fn read_joints(m: &RobotModel, path: &Path) -> Result<Vec<f64>> {
    let bad = |field: String, message: String| CoreError::Config {
        path: path.to_path_buf(),
        field,
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::io(path, e))?;
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| bad(format!("line {}", e.line()), format!("invalid JSON: {e}")))?;
    let Value::Object(map) = v else {
        return Err(bad(
            "(document)".into(),
            "expected an object {\"joint_name\": position}".into(),
        ));
    };
    let mut q = vec![0.0; m.num_dofs()];
    for (name, value) in &map {
        let d = match m.joint_index(name) {
            Some(j) => m.joints[j]
                .dof
                .ok_or_else(|| bad(name.clone(), "is a fixed joint".into()))?,
            None => {
                let hint = gbc_core::config::closest(name, m.dof_names())
                    .map(|c| format!(" (did you mean `{c}`?)"))
                    .unwrap_or_default();
                return Err(bad(
                    name.clone(),
                    format!("no such joint in {}{hint}", m.source.display()),
                ));
            }
        };
        q[d] = value
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| bad(name.clone(), format!("`{value}` is not a finite number")))?;
    }
    Ok(q)
}

fn fk(m: &RobotModel, q: &[f64]) -> Result<Value> {
    let poses = forward_f64(m, None, q)?;
    let mut out = Map::new();
    for (l, p) in m.links.iter().zip(&poses) {
        let r = p.rotation;
        // Same sign convention as the MuJoCo fixtures: w >= 0.
        let s = if r.w < 0.0 { -1.0 } else { 1.0 };
        out.insert(
            l.name.clone(),
            json!({
                "pos": p.translation.to_array(),
                "quat_wxyz": [s * r.w, s * r.x, s * r.y, s * r.z],
            }),
        );
    }
    Ok(Value::Object(out))
}

fn export_mjcf(
    urdf: &Path,
    output: &Path,
    robot_toml: Option<&Path>,
    fixed_base: bool,
    no_ground: bool,
) -> Result<Value> {
    let (model, drives, height) = match robot_toml {
        Some(t) => {
            let robot = gbc_core::robot::description::load_robot(t)?;
            let want = urdf.canonicalize().map_err(|e| CoreError::io(urdf, e))?;
            let have = robot
                .model
                .source
                .canonicalize()
                .unwrap_or(robot.model.source.clone());
            if want != have {
                return Err(CoreError::Config {
                    path: t.to_path_buf(),
                    field: "urdf".into(),
                    message: format!("describes {}, not {}", have.display(), want.display()),
                });
            }
            let drives = gbc_core::physics::DofDrive::from_description(&robot.resolved);
            (
                robot.model,
                Some(drives),
                robot.resolved.default_root_height,
            )
        }
        None => (load_urdf_with(urdf, &UrdfOptions::default())?, None, 0.0),
    };
    let pos = [0.0, 0.0, height];
    let quat = [1.0, 0.0, 0.0, 0.0];
    let opts = MjcfOptions {
        base: if fixed_base {
            MjcfBase::Fixed { pos, quat }
        } else {
            MjcfBase::Floating { pos, quat }
        },
        ground_friction: (!no_ground).then_some(1.0),
        drives,
        ..MjcfOptions::default()
    };
    let xml = to_mjcf(&model, &opts)?;
    gbc_core::io::atomic_write(output, xml.as_bytes())?;
    Ok(json!({
        "output": output.display().to_string(),
        "bodies": model.links.len(),
        "dofs": model.num_dofs(),
        "actuators": opts.drives.as_ref().map_or(0, Vec::len),
        "bytes": xml.len(),
    }))
}
