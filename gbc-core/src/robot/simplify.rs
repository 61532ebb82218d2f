//! Collision simplification: replace a URDF's collision meshes by fitted primitives (box,
//! capsule, sphere) so a robot simulates fast and needs no mesh files.
//!
//! The fit works on the convex hull the loader gives for each collision mesh
//! ([`Shape::ConvexHull`], vertices in the collision frame):
//!
//! 1. an oriented bounding box (OBB): the minimum-volume box over a few candidate frames (the
//!    principal axes of the hull vertices, the collision and link frames, and those frames turned
//!    about each of their axes in 15 degree steps);
//! 2. a shape from the OBB half-extents `a >= b >= c`: a sphere when nearly isotropic
//!    (`a <= sphere_ratio * c`, radius = mean half-extent), a capsule when elongated
//!    (`a >= capsule_ratio * b`, radius = (b + c) / 2, cylinder length = 2a - 2r), else the box;
//! 3. optionally a split into up to `max_parts` slabs along the long axis (the hull clipped
//!    exactly at each cut), kept when it shrinks the total primitive volume enough;
//! 4. feet (links the caller names) always get one box aligned with the link frame's axes that
//!    bounds all their collision meshes: a flat sole exactly at the lowest mesh point, which is
//!    what standing depends on.
//!
//! The output URDF is the source XML text with only two kinds of edits: each mesh `<collision>`
//! is replaced by one `<collision>` per fitted primitive, and each mesh `<visual>` is dropped
//! (primitive visuals stay), as are comments that hold mesh elements. Everything else —
//! inertials, joints, limits, other comments, formatting — is copied byte for byte. The XML is
//! scanned and written by hand (no XML crate) for exactly that reason: a parse-and-serialize
//! round trip would reformat numbers and drop comments.

use crate::error::{CoreError, Result};
use crate::robot::model::{Pose, RobotModel, Shape};
use glam::{DMat3, DQuat, DVec3};
use std::collections::BTreeMap;
use std::path::Path;

/// Which primitive a mesh becomes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PrimitiveKind {
    Box,
    Capsule,
    Sphere,
}

/// Per-link manual settings (hand-tuning), e.g. from a `simplify.toml` beside the robot.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkOverride {
    /// Force this shape instead of the automatic choice.
    #[serde(default)]
    pub shape: Option<PrimitiveKind>,
    /// Force this many slabs along the long axis (1 = one primitive).
    #[serde(default)]
    pub parts: Option<usize>,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimplifyOptions {
    /// Links that get a link-axis-aligned box with its bottom at the lowest mesh point.
    pub feet: Vec<String>,
    /// Long half-extent / middle half-extent at or above which a capsule is used.
    pub capsule_ratio: f64,
    /// Largest / smallest half-extent at or below which a sphere is used.
    pub sphere_ratio: f64,
    /// Most slabs a mesh may be split into automatically (1 disables splitting).
    pub max_parts: usize,
    /// A split into k slabs is kept when its total primitive volume is below this fraction of
    /// the volume with k - 1 slabs.
    pub split_gain: f64,
    /// Keep `<visual>` elements that reference meshes (off: the output needs no mesh files).
    pub keep_mesh_visuals: bool,
    /// Link name -> manual settings.
    pub overrides: BTreeMap<String, LinkOverride>,
}

impl Default for SimplifyOptions {
    fn default() -> Self {
        SimplifyOptions {
            feet: Vec::new(),
            capsule_ratio: 1.8,
            sphere_ratio: 1.25,
            max_parts: 1,
            split_gain: 0.7,
            keep_mesh_visuals: false,
            overrides: BTreeMap::new(),
        }
    }
}

/// One fitted primitive of a link.
#[derive(Clone, Debug, PartialEq)]
pub struct FittedPrimitive {
    /// Link frame <- primitive frame (capsules along the primitive's z axis).
    pub origin: Pose,
    /// `Box`, `Sphere` or `Capsule`.
    pub shape: Shape,
}

impl FittedPrimitive {
    pub fn volume(&self) -> f64 {
        shape_volume(&self.shape)
    }
}

/// What became of one link's collision meshes, for reports and tests.
#[derive(Clone, Debug)]
pub struct LinkFit {
    pub link: String,
    /// `mesh:PATH` of the meshes that were replaced.
    pub sources: Vec<String>,
    pub primitives: Vec<FittedPrimitive>,
    /// How many of `primitives` (in order) came from each of `sources` (a foot: all from one).
    pub parts: Vec<usize>,
    /// Volume of the hull's bounding box in its best frame (sum over meshes), for comparison.
    pub obb_volume: f64,
    /// Volume of the mesh hulls (union), estimated on a grid.
    pub hull_volume: f64,
    /// Fraction of the mesh hulls' volume inside the primitives.
    pub coverage: f64,
    /// Primitive volume outside the mesh hulls, as a fraction of the hull volume (overlapping
    /// primitives count twice, so an upper bound).
    pub excess: f64,
    pub is_foot: bool,
}

/// The rewritten URDF plus what was fitted.
#[derive(Clone, Debug)]
pub struct Simplified {
    pub urdf: String,
    pub fits: Vec<LinkFit>,
}

fn shape_volume(shape: &Shape) -> f64 {
    use std::f64::consts::PI;
    match shape {
        Shape::Box { half_extents: h } => 8.0 * h.x * h.y * h.z,
        Shape::Sphere { radius } => 4.0 / 3.0 * PI * radius.powi(3),
        Shape::Capsule { radius, length } | Shape::Cylinder { radius, length } => {
            PI * radius * radius * length
                + if matches!(shape, Shape::Capsule { .. }) {
                    4.0 / 3.0 * PI * radius.powi(3)
                } else {
                    0.0
                }
        }
        Shape::ConvexHull { .. } => 0.0,
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry: oriented bounding boxes, shape choice, splitting.
// ---------------------------------------------------------------------------------------------

/// An oriented box: `rotation` columns are its axes, `center` and the points in the same frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obb {
    pub center: DVec3,
    pub rotation: DMat3,
    pub half_extents: DVec3,
}

impl Obb {
    pub fn volume(&self) -> f64 {
        8.0 * self.half_extents.x * self.half_extents.y * self.half_extents.z
    }
}

/// Bounding box of `points` with the given axes (columns of `rotation`, orthonormal).
fn box_in_frame(points: &[DVec3], rotation: DMat3) -> Obb {
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    let rt = rotation.transpose();
    for &p in points {
        let l = rt * p;
        lo = lo.min(l);
        hi = hi.max(l);
    }
    Obb {
        center: rotation * ((lo + hi) * 0.5),
        rotation,
        half_extents: (hi - lo) * 0.5,
    }
}

/// Eigenvectors (columns, right-handed) of a symmetric 3x3 matrix by cyclic Jacobi rotations.
fn symmetric_eigenvectors(m: DMat3) -> DMat3 {
    let mut a = m.to_cols_array_2d(); // a[col][row]; symmetric so the layout does not matter
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..50 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        if off < 1e-30 {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A <- J^T A J with J the rotation in the (p, q) plane.
            for row in a.iter_mut() {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            let (rp, rq) = (a[p], a[q]);
            a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
            a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
            for row in &mut v {
                let vp = row[p];
                let vq = row[q];
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    // v[row][col]: column `col` is an eigenvector.
    let col = |c: usize| DVec3::new(v[0][c], v[1][c], v[2][c]).normalize();
    let (x, y) = (col(0), col(1));
    let z = x.cross(y).normalize();
    DMat3::from_cols(x, z.cross(x), z)
}

/// Minimum-volume bounding box over candidate frames: the principal axes of the points and the
/// identity frame, each also turned about each of its own axes in 15 degree steps.
pub fn fit_obb(points: &[DVec3]) -> Obb {
    let n = points.len().max(1) as f64;
    let mean = points.iter().copied().sum::<DVec3>() / n;
    let mut cov = DMat3::ZERO;
    for &p in points {
        let d = p - mean;
        cov += DMat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    let pca = symmetric_eigenvectors(cov / n);
    let mut best = box_in_frame(points, DMat3::IDENTITY);
    for base in [DMat3::IDENTITY, pca] {
        for axis in 0..3 {
            for step in 0..6 {
                let angle = step as f64 * std::f64::consts::PI / 12.0;
                let turn = DMat3::from_axis_angle(base.col(axis), angle);
                let candidate = box_in_frame(points, turn * base);
                if candidate.volume() < best.volume() * (1.0 - 1e-9) {
                    best = candidate;
                }
            }
        }
    }
    canonicalize(best)
}

/// Re-express a box with the axis permutation / signs closest to the identity, so the written
/// `rpy` is small and readable for boxes that are (nearly) aligned with their frame.
fn canonicalize(obb: Obb) -> Obb {
    let cols = [
        obb.rotation.col(0),
        obb.rotation.col(1),
        obb.rotation.col(2),
    ];
    let h = [obb.half_extents.x, obb.half_extents.y, obb.half_extents.z];
    let perms = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let mut best = obb;
    let mut best_trace = f64::NEG_INFINITY;
    for perm in perms {
        for signs in 0..8u8 {
            let s = |i: usize| if signs & (1 << i) != 0 { -1.0 } else { 1.0 };
            let r = DMat3::from_cols(
                cols[perm[0]] * s(0),
                cols[perm[1]] * s(1),
                cols[perm[2]] * s(2),
            );
            if r.determinant() < 0.0 {
                continue;
            }
            let trace = r.x_axis.x + r.y_axis.y + r.z_axis.z;
            if trace > best_trace + 1e-12 {
                best_trace = trace;
                best = Obb {
                    center: obb.center,
                    rotation: r,
                    half_extents: DVec3::new(h[perm[0]], h[perm[1]], h[perm[2]]),
                };
            }
        }
    }
    best
}

/// The primitive for one box given the shape rules (or a forced kind). Returns the primitive's
/// pose in the points' frame.
fn primitive_from_obb(
    obb: &Obb,
    kind: Option<PrimitiveKind>,
    opts: &SimplifyOptions,
) -> (Pose, Shape) {
    let h = obb.half_extents;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| h[j].total_cmp(&h[i]));
    let (a, b, c) = (h[order[0]], h[order[1]], h[order[2]]);
    let kind = kind.unwrap_or(if a <= opts.sphere_ratio * c {
        PrimitiveKind::Sphere
    } else if a >= opts.capsule_ratio * b {
        PrimitiveKind::Capsule
    } else {
        PrimitiveKind::Box
    });
    let rotation = DQuat::from_mat3(&obb.rotation).normalize();
    match kind {
        PrimitiveKind::Box => (
            Pose {
                translation: obb.center,
                rotation,
            },
            Shape::Box { half_extents: h },
        ),
        PrimitiveKind::Sphere => (
            Pose {
                translation: obb.center,
                rotation: DQuat::IDENTITY,
            },
            Shape::Sphere {
                radius: (a + b + c) / 3.0,
            },
        ),
        PrimitiveKind::Capsule => {
            let radius = 0.5 * (b + c);
            let length = (2.0 * a - 2.0 * radius).max(0.0);
            let mut axis = obb.rotation.col(order[0]);
            if axis.z < 0.0 {
                axis = -axis;
            }
            // Shortest turn of z onto the long axis: rpy stays small for near-vertical limbs.
            let rot = DQuat::from_rotation_arc(DVec3::Z, axis).normalize();
            (
                Pose {
                    translation: obb.center,
                    rotation: rot,
                },
                Shape::Capsule { radius, length },
            )
        }
    }
}

/// Points of a convex polytope (given by its vertices) clipped to the slab
/// `lo <= axis . p <= hi`: the vertices inside plus, on each cut plane, the 2-D hull of the
/// intersections of all vertex pairs that straddle it (a superset of the edge intersections, so
/// the hull of the result is exactly the clipped polytope).
fn clip_slab(points: &[DVec3], axis: DVec3, lo: f64, hi: f64) -> Vec<DVec3> {
    let mut out: Vec<DVec3> = points
        .iter()
        .copied()
        .filter(|p| {
            let t = axis.dot(*p);
            t >= lo && t <= hi
        })
        .collect();
    for plane in [lo, hi] {
        let (below, above): (Vec<DVec3>, Vec<DVec3>) =
            points.iter().copied().partition(|p| axis.dot(*p) < plane);
        if below.is_empty() || above.is_empty() {
            continue;
        }
        let mut cut = Vec::with_capacity(below.len() * above.len());
        for &p in &below {
            let tp = axis.dot(p);
            for &q in &above {
                let tq = axis.dot(q);
                let s = (plane - tp) / (tq - tp);
                cut.push(p + (q - p) * s);
            }
        }
        out.extend(hull_in_plane(&cut, axis));
    }
    out
}

/// Vertices of the 2-D convex hull (monotone chain) of coplanar points with plane normal `n`.
fn hull_in_plane(points: &[DVec3], n: DVec3) -> Vec<DVec3> {
    if points.len() <= 3 {
        return points.to_vec();
    }
    let u = n.any_orthonormal_vector();
    let v = n.cross(u);
    let mut idx: Vec<(f64, f64, usize)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| (u.dot(*p), v.dot(*p), i))
        .collect();
    idx.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: (f64, f64, usize), a: (f64, f64, usize), b: (f64, f64, usize)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64, usize)> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64, usize)>> = if pass == 0 {
            Box::new(idx.iter())
        } else {
            Box::new(idx.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull.into_iter().map(|(_, _, i)| points[i]).collect()
}

/// Fit one convex hull (points in their own frame) with `parts` slabs along its long axis.
fn fit_parts(
    points: &[DVec3],
    parts: usize,
    kind: Option<PrimitiveKind>,
    opts: &SimplifyOptions,
) -> Vec<(Pose, Shape)> {
    let whole = fit_obb(points);
    if parts <= 1 {
        return vec![primitive_from_obb(&whole, kind, opts)];
    }
    let h = whole.half_extents;
    let long = if h.x >= h.y && h.x >= h.z {
        0
    } else if h.y >= h.z {
        1
    } else {
        2
    };
    let axis = whole.rotation.col(long);
    let c = axis.dot(whole.center);
    let len = 2.0 * h[long];
    let mut out = Vec::with_capacity(parts);
    for k in 0..parts {
        let lo = c - 0.5 * len + len * k as f64 / parts as f64;
        let hi = c - 0.5 * len + len * (k + 1) as f64 / parts as f64;
        let slab = clip_slab(points, axis, lo - 1e-9, hi + 1e-9);
        if slab.len() < 4 {
            continue;
        }
        out.push(primitive_from_obb(&fit_obb(&slab), kind, opts));
    }
    out
}

fn total_volume(prims: &[(Pose, Shape)]) -> f64 {
    prims.iter().map(|(_, s)| shape_volume(s)).sum()
}

/// Signed distance-ish test: is `p` (in the primitive's parent frame) inside `shape` at `pose`
/// grown by `tol`?
fn inside(pose: &Pose, shape: &Shape, p: DVec3, tol: f64) -> bool {
    let l = pose.inverse().transform_point(p);
    match shape {
        Shape::Box { half_extents } => (l.abs() - *half_extents).max_element() <= tol,
        Shape::Sphere { radius } => l.length() <= radius + tol,
        Shape::Capsule { radius, length } => {
            let z = l.z.clamp(-0.5 * length, 0.5 * length);
            (l - DVec3::new(0.0, 0.0, z)).length() <= radius + tol
        }
        Shape::Cylinder { radius, length } => {
            l.z.abs() <= 0.5 * length + tol && l.truncate().length() <= radius + tol
        }
        Shape::ConvexHull { .. } => false,
    }
}

struct VolumeFit {
    hull_volume: f64,
    covered: f64,
    excess: f64,
}

/// Fit quality by sampling the cell centres of a regular 24^3 grid over the hulls' bounding box
/// (deterministic, ~1e-3 relative for smooth shapes).
fn volume_fit(hulls: &[Vec<DVec3>], prims: &[FittedPrimitive]) -> VolumeFit {
    use parry3d::query::PointQuery;
    let polys: Vec<_> = hulls
        .iter()
        .filter_map(|h| {
            let pts: Vec<parry3d::math::Vector> = h
                .iter()
                .map(|p| parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32))
                .collect();
            parry3d::shape::ConvexPolyhedron::from_convex_hull(&pts)
        })
        .collect();
    let all: Vec<DVec3> = hulls.iter().flatten().copied().collect();
    let bb = box_in_frame(&all, DMat3::IDENTITY);
    let n = 24usize;
    let lo = bb.center - bb.half_extents;
    let cell = bb.half_extents * (2.0 / n as f64);
    let (mut in_hull, mut in_both) = (0usize, 0usize);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = lo + cell * DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5);
                let pf = parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
                if !polys.iter().any(|h| h.contains_local_point(pf)) {
                    continue;
                }
                in_hull += 1;
                if prims.iter().any(|pr| inside(&pr.origin, &pr.shape, p, 0.0)) {
                    in_both += 1;
                }
            }
        }
    }
    let dv = cell.x * cell.y * cell.z;
    let hull_volume = in_hull as f64 * dv;
    if in_hull == 0 {
        return VolumeFit {
            hull_volume,
            covered: 0.0,
            excess: 0.0,
        };
    }
    let prim_volume: f64 = prims.iter().map(|p| p.volume()).sum();
    VolumeFit {
        hull_volume,
        covered: in_both as f64 / in_hull as f64,
        excess: ((prim_volume - in_both as f64 * dv) / hull_volume).max(0.0),
    }
}

// ---------------------------------------------------------------------------------------------
// Whole-robot fit.
// ---------------------------------------------------------------------------------------------

/// Fit primitives to every link's mesh collisions of `model` (loaded with meshes as convex
/// hulls). Links without mesh collisions are left out of the result.
pub fn fit_model(model: &RobotModel, opts: &SimplifyOptions) -> Result<Vec<LinkFit>> {
    for foot in &opts.feet {
        if model.link_index(foot).is_none() {
            return Err(CoreError::Urdf {
                path: model.source.clone(),
                element: format!("link {foot}"),
                message: "named as a foot but the URDF has no such link".into(),
            });
        }
    }
    for name in opts.overrides.keys() {
        if model.link_index(name).is_none() {
            return Err(CoreError::Urdf {
                path: model.source.clone(),
                element: format!("link {name}"),
                message: "has an override but the URDF has no such link".into(),
            });
        }
    }
    let mut fits = Vec::new();
    for link in &model.links {
        let meshes: Vec<_> = link
            .collisions
            .iter()
            .filter_map(|c| match &c.shape {
                Shape::ConvexHull { points } if !points.is_empty() => Some((c, points)),
                _ => None,
            })
            .collect();
        if meshes.is_empty() {
            continue;
        }
        for (c, points) in &meshes {
            if points.iter().any(|p| !p.is_finite()) {
                return Err(CoreError::Mesh {
                    path: model.source.clone(),
                    mesh: c.source.trim_start_matches("mesh:").into(),
                    message: format!("link {}: non-finite vertex", link.name),
                });
            }
        }
        let is_foot = opts.feet.iter().any(|f| f == &link.name);
        let ov = opts.overrides.get(&link.name).cloned().unwrap_or_default();
        // All hull vertices in the link frame, for coverage and feet.
        let link_points: Vec<DVec3> = meshes
            .iter()
            .flat_map(|(c, pts)| pts.iter().map(|p| c.origin.transform_point(*p)))
            .collect();
        let mut primitives = Vec::new();
        let mut parts = Vec::new();
        let mut obb_volume = 0.0;
        if is_foot {
            // One box over all the foot's meshes, aligned with the link axes: flat sole at the
            // lowest point.
            let aabb = box_in_frame(&link_points, DMat3::IDENTITY);
            obb_volume = fit_obb(&link_points).volume();
            primitives.push(FittedPrimitive {
                origin: Pose {
                    translation: aabb.center,
                    rotation: DQuat::IDENTITY,
                },
                shape: Shape::Box {
                    half_extents: aabb.half_extents,
                },
            });
            parts.push(1);
        } else {
            for (c, pts) in &meshes {
                let mut best = fit_parts(pts, 1, ov.shape, opts);
                obb_volume += fit_obb(pts).volume();
                match ov.parts {
                    Some(k) => best = fit_parts(pts, k.max(1), ov.shape, opts),
                    None => {
                        for k in 2..=opts.max_parts.max(1) {
                            let split = fit_parts(pts, k, ov.shape, opts);
                            if total_volume(&split) < opts.split_gain * total_volume(&best) {
                                best = split;
                            } else {
                                break;
                            }
                        }
                    }
                }
                parts.push(best.len());
                primitives.extend(best.into_iter().map(|(pose, shape)| FittedPrimitive {
                    origin: c.origin.mul(&pose),
                    shape,
                }));
            }
        }
        let hulls_link: Vec<Vec<DVec3>> = meshes
            .iter()
            .map(|(c, pts)| pts.iter().map(|p| c.origin.transform_point(*p)).collect())
            .collect();
        let q = volume_fit(&hulls_link, &primitives);
        fits.push(LinkFit {
            link: link.name.clone(),
            sources: meshes.iter().map(|(c, _)| c.source.clone()).collect(),
            primitives,
            parts,
            obb_volume,
            hull_volume: q.hull_volume,
            coverage: q.covered,
            excess: q.excess,
            is_foot,
        });
    }
    Ok(fits)
}

/// Fit `model` and rewrite `source_xml` (the text `model` was loaded from): mesh collisions ->
/// primitives, mesh visuals dropped. `source_name` goes into the header comment.
pub fn simplify_urdf(
    source_xml: &str,
    source_name: &str,
    model: &RobotModel,
    opts: &SimplifyOptions,
) -> Result<Simplified> {
    let fits = fit_model(model, opts)?;
    let urdf = rewrite_urdf(
        source_xml,
        &model.source,
        source_name,
        &fits,
        opts.keep_mesh_visuals,
    )?;
    Ok(Simplified { urdf, fits })
}

// ---------------------------------------------------------------------------------------------
// XML: a minimal scanner that records element spans, and the rewrite.
// ---------------------------------------------------------------------------------------------

#[derive(Clone, Debug)]
struct Element {
    name: String,
    attrs: Vec<(String, String)>,
    /// Byte range of the whole element, start tag to end of end tag.
    start: usize,
    end: usize,
    /// End of the start tag.
    start_tag_end: usize,
    parent: Option<usize>,
    children: Vec<usize>,
}

impl Element {
    fn attr(&self, key: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

fn xml_err(path: &Path, offset: usize, text: &str, message: impl Into<String>) -> CoreError {
    let line = text[..offset.min(text.len())].matches('\n').count() + 1;
    CoreError::Urdf {
        path: path.to_path_buf(),
        element: format!("line {line}"),
        message: message.into(),
    }
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

/// Elements and comment byte ranges of a scanned document.
type Scanned = (Vec<Element>, Vec<(usize, usize)>);

/// Scan `text` into elements (comments, processing instructions, CDATA and DOCTYPE skipped) and
/// the byte ranges of the comments.
fn scan_xml_with_comments(text: &str, path: &Path) -> Result<Scanned> {
    let bytes = text.as_bytes();
    let mut comments = Vec::new();
    let mut elems: Vec<Element> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    let mut i = 0;
    let find = |from: usize, pat: &str| text[from..].find(pat).map(|k| from + k);
    while let Some(lt) = find(i, "<") {
        let rest = &text[lt..];
        if rest.starts_with("<!--") {
            i = find(lt + 4, "-->")
                .ok_or_else(|| xml_err(path, lt, text, "unterminated comment"))?
                + 3;
            comments.push((lt, i));
        } else if rest.starts_with("<?") {
            i = find(lt + 2, "?>").ok_or_else(|| xml_err(path, lt, text, "unterminated <?"))? + 2;
        } else if rest.starts_with("<![CDATA[") {
            i = find(lt + 9, "]]>").ok_or_else(|| xml_err(path, lt, text, "unterminated CDATA"))?
                + 3;
        } else if rest.starts_with("<!") {
            i = find(lt + 2, ">").ok_or_else(|| xml_err(path, lt, text, "unterminated <!"))? + 1;
        } else if rest.starts_with("</") {
            let gt =
                find(lt, ">").ok_or_else(|| xml_err(path, lt, text, "unterminated end tag"))?;
            let name = text[lt + 2..gt].trim();
            let top = stack
                .pop()
                .ok_or_else(|| xml_err(path, lt, text, format!("</{name}> without a start tag")))?;
            if elems[top].name != name {
                return Err(xml_err(
                    path,
                    lt,
                    text,
                    format!("</{name}> closes <{}>", elems[top].name),
                ));
            }
            elems[top].end = gt + 1;
            i = gt + 1;
        } else {
            // Start or empty tag: name, then attributes with quoted values (which may hold '>').
            let mut j = lt + 1;
            while j < bytes.len()
                && !bytes[j].is_ascii_whitespace()
                && bytes[j] != b'>'
                && bytes[j] != b'/'
            {
                j += 1;
            }
            let name = text[lt + 1..j].to_string();
            if name.is_empty() {
                return Err(xml_err(path, lt, text, "empty tag name"));
            }
            let mut attrs = Vec::new();
            let self_closing;
            loop {
                while j < bytes.len() && bytes[j].is_ascii_whitespace() {
                    j += 1;
                }
                if j >= bytes.len() {
                    return Err(xml_err(path, lt, text, format!("unterminated <{name}>")));
                }
                if bytes[j] == b'>' {
                    self_closing = false;
                    j += 1;
                    break;
                }
                if text[j..].starts_with("/>") {
                    self_closing = true;
                    j += 2;
                    break;
                }
                let eq = find(j, "=").ok_or_else(|| {
                    xml_err(path, j, text, format!("<{name}>: attribute without value"))
                })?;
                let key = text[j..eq].trim().to_string();
                let mut q = eq + 1;
                while q < bytes.len() && bytes[q].is_ascii_whitespace() {
                    q += 1;
                }
                let quote = match bytes.get(q) {
                    Some(b'"') => "\"",
                    Some(b'\'') => "'",
                    _ => {
                        return Err(xml_err(
                            path,
                            q,
                            text,
                            format!("<{name}>: attribute {key} not quoted"),
                        ));
                    }
                };
                let close = find(q + 1, quote).ok_or_else(|| {
                    xml_err(
                        path,
                        q,
                        text,
                        format!("<{name}>: unterminated attribute {key}"),
                    )
                })?;
                attrs.push((key, unescape(&text[q + 1..close])));
                j = close + 1;
            }
            let idx = elems.len();
            let parent = stack.last().copied();
            elems.push(Element {
                name,
                attrs,
                start: lt,
                end: j,
                start_tag_end: j,
                parent,
                children: Vec::new(),
            });
            if let Some(p) = parent {
                elems[p].children.push(idx);
            }
            if !self_closing {
                stack.push(idx);
            }
            i = j;
        }
    }
    if let Some(&open) = stack.last() {
        return Err(xml_err(
            path,
            elems[open].start,
            text,
            format!("<{}> is never closed", elems[open].name),
        ));
    }
    Ok((elems, comments))
}

fn contains_mesh(elems: &[Element], e: usize) -> bool {
    elems[e].name == "mesh" || elems[e].children.iter().any(|&c| contains_mesh(elems, c))
}

/// Whitespace-only prefix of the line `pos` is on, or `None` if other text precedes it.
fn line_indent(text: &str, pos: usize) -> Option<&str> {
    let line_start = text[..pos].rfind('\n').map_or(0, |k| k + 1);
    let prefix = &text[line_start..pos];
    prefix
        .chars()
        .all(|c| c == ' ' || c == '\t')
        .then_some(prefix)
}

/// Byte range to delete for an element: whole lines when it stands on lines of its own.
fn removal_span(text: &str, start: usize, end: usize) -> (usize, usize) {
    let line_start = text[..start].rfind('\n').map_or(0, |k| k + 1);
    let after = &text[end..];
    let line_end = after.find('\n').map(|k| end + k + 1).unwrap_or(text.len());
    let own_line_before = text[line_start..start]
        .chars()
        .all(|c| c == ' ' || c == '\t');
    let own_line_after = text[end..line_end].trim().is_empty();
    if own_line_before && own_line_after {
        (line_start, line_end)
    } else {
        (start, end)
    }
}

/// Numbers written with up to 6 decimals (1 um / 1 urad), no trailing zeros, no "-0".
pub fn fmt_num(x: f64) -> String {
    let r = (x * 1e6).round() / 1e6;
    if r == 0.0 {
        return "0".into();
    }
    let s = format!("{r:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

/// URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation.
pub fn quat_to_rpy(q: DQuat) -> [f64; 3] {
    let m = DMat3::from_quat(q.normalize());
    // m.col(c).row: r_ij = m.col(j)[i]
    let r20 = m.x_axis.z;
    let pitch = (-r20).clamp(-1.0, 1.0).asin();
    if r20.abs() < 1.0 - 1e-12 {
        let roll = m.y_axis.z.atan2(m.z_axis.z);
        let yaw = m.x_axis.y.atan2(m.x_axis.x);
        [roll, pitch, yaw]
    } else {
        // Gimbal lock: put everything into yaw.
        let yaw = (-m.y_axis.x).atan2(m.y_axis.y);
        [0.0, pitch, yaw]
    }
}

fn primitive_xml(p: &FittedPrimitive, indent: &str, name_attr: &str) -> String {
    let t = p.origin.translation;
    let rpy = quat_to_rpy(p.origin.rotation);
    let geom = match &p.shape {
        Shape::Box { half_extents: h } => format!(
            "<box size=\"{} {} {}\"/>",
            fmt_num(2.0 * h.x),
            fmt_num(2.0 * h.y),
            fmt_num(2.0 * h.z)
        ),
        Shape::Sphere { radius } => format!("<sphere radius=\"{}\"/>", fmt_num(*radius)),
        Shape::Capsule { radius, length } => {
            format!(
                "<capsule radius=\"{}\" length=\"{}\"/>",
                fmt_num(*radius),
                fmt_num(*length)
            )
        }
        Shape::Cylinder { radius, length } => {
            format!(
                "<cylinder radius=\"{}\" length=\"{}\"/>",
                fmt_num(*radius),
                fmt_num(*length)
            )
        }
        Shape::ConvexHull { .. } => String::new(),
    };
    format!(
        "{indent}<collision{name_attr}>\n{indent}  <origin xyz=\"{} {} {}\" rpy=\"{} {} {}\"/>\n{indent}  <geometry>\n{indent}    {geom}\n{indent}  </geometry>\n{indent}</collision>\n",
        fmt_num(t.x),
        fmt_num(t.y),
        fmt_num(t.z),
        fmt_num(rpy[0]),
        fmt_num(rpy[1]),
        fmt_num(rpy[2]),
    )
}

fn xml_escape_attr(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
}

/// Replace the mesh collisions of the links in `fits` by their primitives and drop mesh visuals
/// and comments that contain mesh elements (unless `keep_mesh_visuals`). A foot's primitive replaces its first mesh collision and its
/// other mesh collisions are removed.
pub fn rewrite_urdf(
    text: &str,
    path: &Path,
    source_name: &str,
    fits: &[LinkFit],
    keep_mesh_visuals: bool,
) -> Result<String> {
    let (elems, comments) = scan_xml_with_comments(text, path)?;
    let root = elems
        .iter()
        .position(|e| e.parent.is_none())
        .ok_or_else(|| CoreError::Urdf {
            path: path.to_path_buf(),
            element: "robot".into(),
            message: "no root element".into(),
        })?;
    if elems[root].name != "robot" {
        return Err(CoreError::Urdf {
            path: path.to_path_buf(),
            element: elems[root].name.clone(),
            message: "root element is not <robot>".into(),
        });
    }
    // (start, end, replacement), applied back to front.
    let mut edits: Vec<(usize, usize, String)> = Vec::new();
    // Commented-out mesh elements are dead references to files the output must not need.
    if !keep_mesh_visuals {
        for &(s, e) in &comments {
            if text[s..e].contains("<mesh") {
                let (s, e) = removal_span(text, s, e);
                edits.push((s, e, String::new()));
            }
        }
    }
    let mut seen = vec![false; fits.len()];
    for &l in &elems[root].children {
        let link = &elems[l];
        if link.name != "link" {
            continue;
        }
        let name = link.attr("name").unwrap_or_default();
        let fit = fits.iter().position(|f| f.link == name);
        let mut mesh_collisions = Vec::new();
        for &c in &link.children {
            let child = &elems[c];
            if child.name == "collision" && contains_mesh(&elems, c) {
                mesh_collisions.push(c);
            } else if child.name == "visual" && !keep_mesh_visuals && contains_mesh(&elems, c) {
                let (s, e) = removal_span(text, child.start, child.end);
                edits.push((s, e, String::new()));
            }
        }
        let Some(fi) = fit else {
            if let Some(&c) = mesh_collisions.first() {
                return Err(xml_err(
                    path,
                    elems[c].start,
                    text,
                    format!("link {name}: mesh collision without a fit"),
                ));
            }
            continue;
        };
        seen[fi] = true;
        let f = &fits[fi];
        let expected = if f.is_foot {
            mesh_collisions.len().min(1)
        } else {
            f.sources.len()
        };
        if mesh_collisions.len() != f.sources.len() || expected == 0 {
            return Err(xml_err(
                path,
                link.start,
                text,
                format!(
                    "link {name}: {} mesh collisions in the XML but {} in the model",
                    mesh_collisions.len(),
                    f.sources.len()
                ),
            ));
        }
        // Primitives are listed mesh by mesh in order; split them back per mesh by count.
        let per_mesh: Vec<Vec<&FittedPrimitive>> = if f.is_foot {
            let mut v = vec![Vec::new(); mesh_collisions.len()];
            v[0] = f.primitives.iter().collect();
            v
        } else {
            distribute(f, mesh_collisions.len())
        };
        for (k, &c) in mesh_collisions.iter().enumerate() {
            let col = &elems[c];
            let (s, e) = removal_span(text, col.start, col.end);
            let indent = line_indent(text, col.start).unwrap_or("    ");
            let name_attr = col
                .attr("name")
                .map(|n| format!(" name=\"{}\"", xml_escape_attr(n)))
                .unwrap_or_default();
            let mut rep: String = per_mesh[k]
                .iter()
                .map(|p| primitive_xml(p, indent, &name_attr))
                .collect();
            if (s, e) == (col.start, col.end) {
                // Not on its own line: keep the surrounding layout.
                rep = rep.trim().to_string();
            }
            edits.push((s, e, rep));
        }
    }
    if let Some(fi) = seen.iter().position(|s| !s) {
        return Err(CoreError::Urdf {
            path: path.to_path_buf(),
            element: format!("link {}", fits[fi].link),
            message: "fitted but not found in the XML".into(),
        });
    }
    // Header comment after the <robot> start tag.
    let header = format!(
        "\n  <!-- Generated by gbc-core robot::simplify (examples/author_primitive_urdf.rs) from {}:\n       mesh collisions replaced by fitted primitives, mesh visuals {}; everything else copied verbatim. -->",
        source_name.replace("--", "-"),
        if keep_mesh_visuals { "kept" } else { "dropped" }
    );
    let rs = elems[root].start_tag_end;
    edits.push((rs, rs, header));
    edits.sort_by_key(|e| std::cmp::Reverse(e.0));
    let mut out = text.to_string();
    for (s, e, rep) in edits {
        out.replace_range(s..e, &rep);
    }
    Ok(out)
}

/// Split a non-foot fit's primitives back to its meshes by `LinkFit::parts`.
fn distribute(f: &LinkFit, meshes: usize) -> Vec<Vec<&FittedPrimitive>> {
    let mut out = vec![Vec::new(); meshes];
    let counts = &f.parts;
    let mut it = f.primitives.iter();
    for (k, &n) in counts.iter().enumerate().take(meshes) {
        out[k] = it.by_ref().take(n).collect();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::model::{Collision, Inertial, Link};

    /// Corners and edge midpoints of a box (enough points for a hull).
    fn box_points(h: DVec3, pose: &Pose) -> Vec<DVec3> {
        let mut pts = Vec::new();
        for i in -1..=1 {
            for j in -1..=1 {
                for k in -1..=1 {
                    if i * j * k != 0 || (i == 0) as i32 + (j == 0) as i32 + (k == 0) as i32 == 1 {
                        pts.push(pose.transform_point(DVec3::new(
                            i as f64 * h.x,
                            j as f64 * h.y,
                            k as f64 * h.z,
                        )));
                    }
                }
            }
        }
        pts
    }

    fn cylinder_points(r: f64, half_len: f64, pose: &Pose) -> Vec<DVec3> {
        let mut pts = Vec::new();
        for k in 0..36 {
            let a = k as f64 * std::f64::consts::TAU / 36.0;
            for z in [-half_len, half_len] {
                pts.push(pose.transform_point(DVec3::new(r * a.cos(), r * a.sin(), z)));
            }
        }
        pts
    }

    fn sphere_points(r: f64, c: DVec3) -> Vec<DVec3> {
        let mut pts = Vec::new();
        for i in 0..12 {
            let th = (i as f64 + 0.5) * std::f64::consts::PI / 12.0;
            for k in 0..24 {
                let ph = k as f64 * std::f64::consts::TAU / 24.0;
                pts.push(c + r * DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()));
            }
        }
        pts
    }

    fn one_link_model(name: &str, collisions: Vec<Collision>) -> RobotModel {
        RobotModel {
            name: "t".into(),
            source: "t.urdf".into(),
            links: vec![Link {
                name: name.into(),
                parent_joint: None,
                inertial: Inertial::ZERO,
                collisions,
            }],
            joints: vec![],
            dofs: vec![],
        }
    }

    #[test]
    fn rpy_round_trip() {
        for rpy in [
            [0.3, -0.2, 1.1],
            [0.0, 0.0, 0.0],
            [-2.5, 1.2, -0.7],
            [0.1, std::f64::consts::FRAC_PI_2, 0.0],
        ] {
            let q = Pose::from_xyz_rpy([0.0; 3], rpy).rotation;
            let back = Pose::from_xyz_rpy([0.0; 3], quat_to_rpy(q)).rotation;
            assert!(q.dot(back).abs() > 1.0 - 1e-12, "{rpy:?}");
        }
    }

    #[test]
    fn obb_recovers_a_rotated_box() {
        let pose = Pose::from_xyz_rpy([0.1, -0.2, 0.3], [0.4, -0.3, 0.9]);
        let h = DVec3::new(0.3, 0.1, 0.05);
        let obb = fit_obb(&box_points(h, &pose));
        let mut got = obb.half_extents.to_array();
        got.sort_by(f64::total_cmp);
        assert!(
            (got[0] - 0.05).abs() < 1e-9
                && (got[1] - 0.1).abs() < 1e-9
                && (got[2] - 0.3).abs() < 1e-9,
            "{got:?}"
        );
        assert!((obb.center - pose.translation).length() < 1e-9);
        assert!((obb.volume() - 8.0 * 0.3 * 0.1 * 0.05).abs() < 1e-12);
    }

    #[test]
    fn shapes_by_aspect_ratio() {
        let opts = SimplifyOptions::default();
        // A slanted cylinder r = 0.04, cylinder length 0.3 -> capsule r = 0.04 along its axis,
        // length = 2 * 0.15 - 2 * 0.04 (the capsule spans the same total length).
        let pose = Pose::from_xyz_rpy([0.0, 0.0, -0.2], [0.2, 0.1, 0.0]);
        let pts = cylinder_points(0.04, 0.15, &pose);
        let (p, s) = primitive_from_obb(&fit_obb(&pts), None, &opts);
        let Shape::Capsule { radius, length } = s else {
            panic!("expected a capsule, got {s:?}")
        };
        assert!((radius - 0.04).abs() < 5e-4, "{radius}");
        assert!((length - (0.3 - 0.08)).abs() < 1e-3, "{length}");
        let axis = p.rotation * DVec3::Z;
        assert!(axis.dot(pose.rotation * DVec3::Z).abs() > 1.0 - 1e-6);
        assert!((p.translation - pose.translation).length() < 1e-6);
        // A sphere.
        let (p, s) = primitive_from_obb(
            &fit_obb(&sphere_points(0.07, DVec3::new(0.01, 0.02, 0.03))),
            None,
            &opts,
        );
        let Shape::Sphere { radius } = s else {
            panic!("expected a sphere, got {s:?}")
        };
        assert!((radius - 0.07).abs() < 2e-3, "{radius}");
        assert!((p.translation - DVec3::new(0.01, 0.02, 0.03)).length() < 1e-6);
        // A 3:2:1 block is a box.
        let (_, s) = primitive_from_obb(
            &fit_obb(&box_points(DVec3::new(0.3, 0.2, 0.1), &Pose::IDENTITY)),
            None,
            &opts,
        );
        assert_eq!(
            s,
            Shape::Box {
                half_extents: DVec3::new(0.3, 0.2, 0.1)
            }
        );
    }

    #[test]
    fn clipping_a_cube_into_slabs() {
        let pts = box_points(DVec3::ONE, &Pose::IDENTITY);
        let lower = box_in_frame(&clip_slab(&pts, DVec3::X, -1.0, 0.0), DMat3::IDENTITY);
        assert!((lower.center - DVec3::new(-0.5, 0.0, 0.0)).length() < 1e-12);
        assert!((lower.half_extents - DVec3::new(0.5, 1.0, 1.0)).length() < 1e-12);
        // An L-shaped (non-convex) pair of boxes splits better than it boxes as a whole:
        // here a long thin bar: 3 parts of a bar give the same volume as 1, so no split is kept.
        let opts = SimplifyOptions {
            max_parts: 3,
            ..Default::default()
        };
        let bar = box_points(DVec3::new(0.5, 0.1, 0.1), &Pose::IDENTITY);
        assert_eq!(fit_parts(&bar, 3, Some(PrimitiveKind::Box), &opts).len(), 3);
        let v3 = total_volume(&fit_parts(&bar, 3, Some(PrimitiveKind::Box), &opts));
        assert!((v3 - 8.0 * 0.5 * 0.1 * 0.1).abs() < 1e-9, "{v3}");
    }

    #[test]
    fn a_wedge_splits_into_tighter_parts() {
        // A wedge (triangle prism): its box wastes half its volume; two slabs waste a quarter.
        let mut pts = Vec::new();
        for y in [-0.05, 0.05] {
            pts.extend([
                DVec3::new(0.0, y, 0.0),
                DVec3::new(0.4, y, 0.0),
                DVec3::new(0.0, y, 0.2),
            ]);
        }
        let opts = SimplifyOptions {
            max_parts: 2,
            ..Default::default()
        };
        let one = total_volume(&fit_parts(&pts, 1, Some(PrimitiveKind::Box), &opts));
        let two = total_volume(&fit_parts(&pts, 2, Some(PrimitiveKind::Box), &opts));
        assert!(two < 0.8 * one, "one {one} two {two}");
    }

    #[test]
    fn feet_get_a_link_aligned_box_with_the_sole_at_the_lowest_point() {
        // A foot mesh turned by 20 degrees about z inside a collision frame 3 cm down.
        let origin = Pose::from_xyz_rpy([0.02, 0.0, -0.03], [0.0, 0.0, 0.35]);
        let pts = box_points(DVec3::new(0.1, 0.04, 0.02), &Pose::IDENTITY);
        let lowest = pts
            .iter()
            .map(|p| origin.transform_point(*p).z)
            .fold(f64::INFINITY, f64::min);
        let model = one_link_model(
            "foot",
            vec![Collision {
                origin,
                shape: Shape::ConvexHull { points: pts },
                source: "mesh:foot.stl".into(),
            }],
        );
        let opts = SimplifyOptions {
            feet: vec!["foot".into()],
            ..Default::default()
        };
        let fits = fit_model(&model, &opts).unwrap();
        let p = &fits[0].primitives[0];
        assert_eq!(p.origin.rotation, DQuat::IDENTITY);
        let Shape::Box { half_extents } = p.shape else {
            panic!()
        };
        assert!((p.origin.translation.z - half_extents.z - lowest).abs() < 1e-12);
        assert!((lowest - (-0.05)).abs() < 1e-12);
        // The rotated foot box is inside its axis-aligned bound: all covered, and the excess is
        // the bound's extra volume: (0.2 cos + 0.08 sin)(0.2 sin + 0.08 cos) / (0.2 * 0.08) - 1.
        assert!(fits[0].coverage > 0.99, "{}", fits[0].coverage);
        let (c, s) = (0.35f64.cos(), 0.35f64.sin());
        let want = (0.2 * c + 0.08 * s) * (0.2 * s + 0.08 * c) / (0.2 * 0.08) - 1.0;
        assert!(
            (fits[0].excess - want).abs() < 0.05,
            "{} vs {want}",
            fits[0].excess
        );
    }

    #[test]
    fn unknown_foot_is_an_error() {
        let model = one_link_model("a", vec![]);
        let opts = SimplifyOptions {
            feet: vec!["b".into()],
            ..Default::default()
        };
        let e = fit_model(&model, &opts).unwrap_err().to_string();
        assert!(e.contains("link b"), "{e}");
    }

    const SRC: &str = r#"<?xml version="1.0"?>
<robot name="t">
  <!-- <link name="commented"><collision><geometry><mesh filename="x.stl"/></geometry></collision></link> -->
  <link name="a">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="1.234E+00"/>
      <inertia ixx="1e-3" ixy="0" ixz="0" iyy="2e-3" iyz="0" izz="3e-3"/>
    </inertial>
    <visual>
      <geometry><mesh filename="a.stl"/></geometry>
    </visual>
    <visual>
      <geometry><sphere radius="0.1"/></geometry>
    </visual>
    <collision name="c0">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <mesh filename="a.stl"/>
      </geometry>
    </collision>
    <collision>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
    </collision>
  </link>
</robot>
"#;

    #[test]
    fn rewrite_replaces_mesh_collisions_and_keeps_the_rest() {
        let h = DVec3::new(0.2, 0.15, 0.1);
        let model = one_link_model(
            "a",
            vec![
                Collision {
                    origin: Pose::IDENTITY,
                    shape: Shape::ConvexHull {
                        points: box_points(h, &Pose::IDENTITY),
                    },
                    source: "mesh:a.stl".into(),
                },
                Collision {
                    origin: Pose::IDENTITY,
                    shape: Shape::Cylinder {
                        radius: 0.04,
                        length: 0.2,
                    },
                    source: "cylinder".into(),
                },
            ],
        );
        let out = simplify_urdf(SRC, "t.urdf", &model, &SimplifyOptions::default()).unwrap();
        let u = &out.urdf;
        assert!(!u.contains("<mesh filename=\"a.stl\""), "{u}");
        assert!(
            !u.contains("commented"),
            "a comment holding a mesh is dropped: {u}"
        );
        assert!(u.contains("<mass value=\"1.234E+00\"/>"));
        assert!(u.contains("<sphere radius=\"0.1\"/>"));
        assert!(u.contains("<cylinder radius=\"0.04\" length=\"0.2\"/>"));
        assert!(u.contains("<collision name=\"c0\">\n      <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/>\n      <geometry>\n        <box size=\"0.4 0.3 0.2\"/>"), "{u}");
        // Every other source line is still there, in order.
        let mut rest = u.lines();
        for line in SRC.lines().filter(|l| {
            !l.contains("mesh")
                && !l.contains("commented")
                && !l.contains("c0")
                && !l.contains("<visual>")
        }) {
            if line.trim() == "</visual>"
                || line.trim().starts_with("<origin xyz=\"0 0 0\"")
                || line.trim().starts_with("<geometry>")
                || line.trim().starts_with("</geometry>")
                || line.trim() == "</collision>"
            {
                continue;
            }
            assert!(rest.any(|l| l == line), "line lost or reordered: {line}");
        }
        let parsed =
            crate::robot::urdf::load_urdf_str(u, Path::new("."), Path::new("out.urdf")).unwrap();
        assert_eq!(parsed.links[0].collisions.len(), 2);
        assert_eq!(
            parsed.links[0].collisions[0].shape,
            Shape::Box { half_extents: h }
        );
        assert_eq!(parsed.links[0].inertial.mass, 1.234);
    }

    #[test]
    fn xml_errors_name_the_line() {
        let e = scan_xml_with_comments("<robot>\n<link name=\"a\">\n</robot>", Path::new("x.urdf"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.urdf") && e.contains("line 3"), "{e}");
    }

    #[test]
    fn numbers_are_short() {
        assert_eq!(fmt_num(0.1), "0.1");
        assert_eq!(fmt_num(-0.0000001), "0");
        assert_eq!(fmt_num(1.0), "1");
        assert_eq!(fmt_num(-0.1234567), "-0.123457");
    }
}
