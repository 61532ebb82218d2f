//! Collision meshes: STL (binary or ASCII) and Wavefront OBJ vertices, reduced to convex hulls
//! with parry. The simulator collides convex shapes only, so a link mesh becomes the hull of
//! its (scaled) vertices; primitives stay primitives.

use glam::DVec3;
use std::path::Path;

/// Why a mesh could not be turned into a hull (the caller adds the URDF and mesh paths).
#[derive(Debug)]
pub enum MeshError {
    NotFound,
    Unsupported(String),
    Read(String),
    Degenerate(String),
}

impl std::fmt::Display for MeshError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MeshError::NotFound => write!(f, "file not found"),
            MeshError::Unsupported(ext) => {
                write!(f, "unsupported mesh format `{ext}` (supported: .stl, .obj)")
            }
            MeshError::Read(m) => write!(f, "cannot read: {m}"),
            MeshError::Degenerate(m) => write!(f, "no convex hull: {m}"),
        }
    }
}

/// Reads the vertices of an STL or OBJ file (format chosen by extension, case-insensitive).
pub fn read_mesh_vertices(path: &Path) -> Result<Vec<DVec3>, MeshError> {
    if !path.is_file() {
        return Err(MeshError::NotFound);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "stl" => read_stl_vertices(path),
        "obj" => {
            let text = std::fs::read_to_string(path).map_err(|e| MeshError::Read(e.to_string()))?;
            parse_obj_vertices(&text)
        }
        other => Err(MeshError::Unsupported(if other.is_empty() {
            "(no extension)".to_string()
        } else {
            format!(".{other}")
        })),
    }
}

fn read_stl_vertices(path: &Path) -> Result<Vec<DVec3>, MeshError> {
    let file = std::fs::File::open(path).map_err(|e| MeshError::Read(e.to_string()))?;
    let mut reader = std::io::BufReader::new(file);
    let mesh = stl_io::read_stl(&mut reader).map_err(|e| MeshError::Read(e.to_string()))?;
    Ok(mesh
        .vertices
        .iter()
        .map(|v| DVec3::new(v.0[0] as f64, v.0[1] as f64, v.0[2] as f64))
        .collect())
}

/// The `v x y z [w]` lines of a Wavefront OBJ; faces are irrelevant to a hull.
pub fn parse_obj_vertices(text: &str) -> Result<Vec<DVec3>, MeshError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        if it.next() != Some("v") {
            continue;
        }
        let mut c = [0.0f64; 3];
        for slot in &mut c {
            let tok = it.next().ok_or_else(|| {
                MeshError::Read(format!("line {}: vertex needs 3 numbers", i + 1))
            })?;
            *slot = tok
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| MeshError::Read(format!("line {}: bad number `{tok}`", i + 1)))?;
        }
        out.push(DVec3::from_array(c));
    }
    Ok(out)
}

/// Vertices of the convex hull of `points` (each scaled component-wise by `scale`), without
/// duplicates, in parry's (deterministic) output order.
pub fn convex_hull_points(points: &[DVec3], scale: DVec3) -> Result<Vec<DVec3>, MeshError> {
    if let Some(bad) = points.iter().find(|p| !p.is_finite()) {
        return Err(MeshError::Read(format!("non-finite vertex {bad}")));
    }
    if !scale.is_finite() || scale.cmpeq(DVec3::ZERO).any() {
        return Err(MeshError::Degenerate(format!(
            "scale {scale} has a zero or non-finite entry"
        )));
    }
    let pts: Vec<parry3d::math::Vector3> = points
        .iter()
        .map(|p| {
            let s = *p * scale;
            parry3d::math::Vector3::new(s.x as f32, s.y as f32, s.z as f32)
        })
        .collect();
    if pts.len() < 4 {
        return Err(MeshError::Degenerate(format!(
            "{} vertices (need at least 4)",
            pts.len()
        )));
    }
    // parry's quickhull can still panic on pathological (e.g. all-coplanar) input despite the
    // `try_` name; a bad mesh file must give an error, never abort the program.
    let hull = std::panic::catch_unwind(|| parry3d::transformation::try_convex_hull(&pts));
    let (verts, faces) = match hull {
        Ok(Ok(h)) => h,
        Ok(Err(e)) => return Err(MeshError::Degenerate(e.to_string())),
        Err(_) => return Err(MeshError::Degenerate("hull computation failed".to_string())),
    };
    // A flat (coplanar) mesh gives a zero-volume "hull" that no simulator can collide with.
    let vol: f64 = faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| verts[i as usize].as_dvec3());
            a.dot(b.cross(c)) / 6.0
        })
        .sum();
    let (lo, hi) = verts
        .iter()
        .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v.as_dvec3()), hi.max(v.as_dvec3()))
        });
    let extent = (hi - lo).max_element();
    // (NaN volume or extent also lands here.)
    if vol.abs().partial_cmp(&(1e-9 * extent.powi(3))) != Some(std::cmp::Ordering::Greater) {
        return Err(MeshError::Degenerate(format!(
            "the mesh is flat (hull volume {vol:.3e})"
        )));
    }
    let mut out: Vec<DVec3> = Vec::with_capacity(verts.len());
    let mut seen = std::collections::HashSet::with_capacity(verts.len());
    for v in verts {
        let key = [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
        if seen.insert(key) {
            out.push(DVec3::new(v.x as f64, v.y as f64, v.z as f64));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_cube_with_interior_points() {
        let mut pts = Vec::new();
        for x in [-1.0, 1.0] {
            for y in [-1.0, 1.0] {
                for z in [-1.0, 1.0] {
                    pts.push(DVec3::new(x, y, z));
                    pts.push(DVec3::new(x, y, z)); // duplicates as in STL triangle soups
                }
            }
        }
        pts.push(DVec3::new(0.1, 0.2, -0.3));
        let hull = convex_hull_points(&pts, DVec3::new(2.0, 1.0, 0.5)).unwrap();
        assert_eq!(hull.len(), 8);
        for p in &hull {
            assert_eq!(p.abs(), DVec3::new(2.0, 1.0, 0.5));
        }
    }

    #[test]
    fn flat_and_tiny_meshes_are_errors() {
        let flat = [DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::new(1.0, 1.0, 0.0)];
        assert!(convex_hull_points(&flat, DVec3::ONE).is_err());
        assert!(convex_hull_points(&flat[..2], DVec3::ONE).is_err());
        assert!(parse_obj_vertices("v 1 2\n").is_err());
        assert_eq!(
            parse_obj_vertices("# c\nv 1 2 3\nvn 0 0 1\nf 1 1 1\n")
                .unwrap()
                .len(),
            1
        );
    }
}
