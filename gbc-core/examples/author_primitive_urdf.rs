//! Author a mesh-free URDF: every collision mesh of SRC.urdf replaced by fitted primitives
//! (boxes / capsules / spheres), mesh visuals dropped, everything else copied verbatim.
//!
//! ```text
//! cargo run -p gbc-core --example author_primitive_urdf -- SRC.urdf OUT.urdf \
//!     [--feet left_ankle_roll_link,right_ankle_roll_link] [--tune simplify.toml]
//! ```
//!
//! `--tune` reads a TOML [`SimplifyOptions`] (thresholds and per-link `[overrides.LINK]` with
//! `shape` / `parts`); `--feet` adds to its `feet`. Prints one line per fitted link: the mesh
//! hull volume, the share of it the primitives cover and the primitives' volume outside it.

use anyhow::{Context, Result, bail};
use gbc_core::robot::load_urdf;
use gbc_core::robot::simplify::{SimplifyOptions, simplify_urdf};
use std::io::Write;
use std::path::{Path, PathBuf};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut positional = Vec::new();
    let mut feet: Vec<String> = Vec::new();
    let mut tune: Option<PathBuf> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--feet" => {
                let v = it
                    .next()
                    .context("--feet needs a comma-separated list of link names")?;
                feet.extend(v.split(',').filter(|s| !s.is_empty()).map(str::to_string));
            }
            "--tune" => tune = Some(PathBuf::from(it.next().context("--tune needs a file")?)),
            "-h" | "--help" => {
                println!(
                    "usage: author_primitive_urdf SRC.urdf OUT.urdf [--feet a,b] [--tune simplify.toml]"
                );
                return Ok(());
            }
            s if s.starts_with("--") => bail!("unknown option {s}"),
            _ => positional.push(PathBuf::from(a)),
        }
    }
    let [src, out] = positional.as_slice() else {
        bail!("usage: author_primitive_urdf SRC.urdf OUT.urdf [--feet a,b] [--tune simplify.toml]");
    };
    let mut opts = match &tune {
        Some(t) => {
            let text =
                std::fs::read_to_string(t).with_context(|| format!("reading {}", t.display()))?;
            toml::from_str::<SimplifyOptions>(&text)
                .with_context(|| format!("parsing {}", t.display()))?
        }
        None => SimplifyOptions::default(),
    };
    for f in feet {
        if !opts.feet.contains(&f) {
            opts.feet.push(f);
        }
    }
    let xml = std::fs::read_to_string(src).with_context(|| format!("reading {}", src.display()))?;
    // Meshes are read and reduced to convex hulls; a mesh that cannot be read is an error.
    let model = load_urdf(src)?;
    let source_name = src
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let result = simplify_urdf(&xml, &source_name, &model, &opts)?;
    println!(
        "{:<28} {:<4} {:>9} {:>7} {:>7}  primitives",
        "link", "", "mesh m^3", "covered", "excess"
    );
    for f in &result.fits {
        let shapes: Vec<String> = f.primitives.iter().map(|p| describe(&p.shape)).collect();
        println!(
            "{:<28} {:<4} {:>9.6} {:>6.1}% {:>6.1}%  {}",
            f.link,
            if f.is_foot { "foot" } else { "" },
            f.hull_volume,
            100.0 * f.coverage,
            100.0 * f.excess,
            shapes.join(" + ")
        );
    }
    write_atomic(out, result.urdf.as_bytes())?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn describe(s: &gbc_core::robot::Shape) -> String {
    use gbc_core::robot::Shape;
    match s {
        Shape::Box { half_extents: h } => {
            format!("box {:.3}x{:.3}x{:.3}", 2.0 * h.x, 2.0 * h.y, 2.0 * h.z)
        }
        Shape::Capsule { radius, length } => format!("capsule r{radius:.3} l{length:.3}"),
        Shape::Sphere { radius } => format!("sphere r{radius:.3}"),
        Shape::Cylinder { radius, length } => format!("cylinder r{radius:.3} l{length:.3}"),
        Shape::ConvexHull { points } => format!("hull {}", points.len()),
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("temp file in {}", dir.display()))?;
    tmp.write_all(bytes)?;
    // A temp file is created owner-only; the result is an ordinary readable asset.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))?;
    }
    tmp.persist(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
