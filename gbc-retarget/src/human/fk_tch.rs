//! Differentiable human FK in tch: batched `[B, J, 3]` axis-angle + `[B, 3]` root translation
//! -> `[B, J, 3]` global joint positions, differentiable w.r.t. the rotations, the root and the
//! skeleton (offsets, or body height and segment scales through [`parametric_offsets`]).

use tch::{Device, Kind, Tensor};

use super::skeleton::{HumanSkeleton, NUM_JOINTS, NUM_SEGMENTS, parent, unit_rest_offsets};

/// Below this squared angle the Taylor series replaces sin/cos terms (and keeps the gradient
/// finite: the exact branch is evaluated on a clamped value there).
const SMALL_ANGLE_SQ: f64 = 1e-8;

/// Rodrigues' formula: `[..., 3]` rotation vectors -> `[..., 3, 3]` rotation matrices,
/// `R = I + A K + B K²` with `A = sin θ / θ`, `B = (1 − cos θ) / θ²`, `K = [v]×` of the
/// unnormalised vector (so no division by θ appears at θ = 0).
pub fn rodrigues(aa: &Tensor) -> Tensor {
    let theta_sq = (aa * aa).sum_dim_intlist(-1, true, aa.kind()); // [..., 1]
    let small = theta_sq.lt(SMALL_ANGLE_SQ);
    let safe_sq = theta_sq.where_self(&small.logical_not(), &theta_sq.ones_like());
    let theta = safe_sq.sqrt();
    let a_exact = theta.sin() / &theta;
    let b_exact = (theta.ones_like() - theta.cos()) / &safe_sq;
    let a_taylor = theta_sq.ones_like() - &theta_sq / 6.0;
    let b_taylor = theta_sq.ones_like() * 0.5 - &theta_sq / 24.0;
    let a = a_taylor.where_self(&small, &a_exact).unsqueeze(-1); // [..., 1, 1]
    let b = b_taylor.where_self(&small, &b_exact).unsqueeze(-1);
    let (x, y, z) = (aa.select(-1, 0), aa.select(-1, 1), aa.select(-1, 2));
    let zero = x.zeros_like();
    let k = Tensor::stack(
        &[
            Tensor::stack(&[&zero, &(-&z), &y], -1),
            Tensor::stack(&[&z, &zero, &(-&x)], -1),
            Tensor::stack(&[&(-&y), &x, &zero], -1),
        ],
        -2,
    );
    let eye = Tensor::eye(3, (aa.kind(), aa.device()));
    let k2 = k.matmul(&k);
    eye + a * &k + b * k2
}

/// Rest offsets of a fixed skeleton as a `[J, 3]` tensor.
pub fn skeleton_offsets(skel: &HumanSkeleton, kind: Kind, device: Device) -> Tensor {
    let flat: Vec<f64> = skel.offsets.iter().flat_map(|o| o.to_array()).collect();
    Tensor::from_slice(&flat)
        .view([NUM_JOINTS as i64, 3])
        .to_kind(kind)
        .to_device(device)
}

/// Offsets of the parametric skeleton from a scalar `height` (m) and a `[NUM_SEGMENTS]` scale
/// vector, as a `[J, 3]` tensor; differentiable w.r.t. both (calibration fits them). With a
/// symmetric `[NUM_SEGMENT_KINDS]` vector `s`, pass
/// `s.index_select(0, &Tensor::from_slice(&SYMMETRIC_INDEX as i64))`.
pub fn parametric_offsets(height: &Tensor, scales: &Tensor) -> Tensor {
    let unit = unit_rest_offsets();
    let flat: Vec<f64> = unit.iter().flat_map(|(o, _)| o.to_array()).collect();
    let seg: Vec<i64> = unit.iter().map(|(_, s)| s.index() as i64).collect();
    debug_assert_eq!(scales.size().last().copied(), Some(NUM_SEGMENTS as i64));
    let unit = Tensor::from_slice(&flat)
        .view([NUM_JOINTS as i64, 3])
        .to_kind(scales.kind())
        .to_device(scales.device());
    let idx = Tensor::from_slice(&seg).to_device(scales.device());
    let per_joint = scales.index_select(0, &idx).unsqueeze(-1); // [J, 1]
    unit * per_joint * height
}

/// Global joint positions `[B, J, 3]` from axis-angle `[B, J, 3]`, root translation `[B, 3]`
/// and offsets `[J, 3]` (shared) or `[B, J, 3]` (per sample). `J` may be a prefix of the
/// SMPL+H joints (22: the body), since every joint's parent comes before it.
pub fn forward_kinematics(axis_angle: &Tensor, root: &Tensor, offsets: &Tensor) -> Tensor {
    forward_kinematics_full(axis_angle, root, offsets).0
}

/// Like [`forward_kinematics`], also returning the global rotation matrices `[B, J, 3, 3]`.
pub fn forward_kinematics_full(
    axis_angle: &Tensor,
    root: &Tensor,
    offsets: &Tensor,
) -> (Tensor, Tensor) {
    let (b, n) = (axis_angle.size()[0], axis_angle.size()[1]);
    debug_assert!(n as usize <= NUM_JOINTS);
    let local = rodrigues(axis_angle); // [B, J, 3, 3]
    let offsets = if offsets.dim() == 2 {
        offsets.unsqueeze(0).expand([b, n, 3], false)
    } else {
        offsets.shallow_clone()
    };
    let mut rot: Vec<Tensor> = Vec::with_capacity(n as usize);
    let mut pos: Vec<Tensor> = Vec::with_capacity(n as usize);
    rot.push(local.select(1, 0));
    pos.push(root.shallow_clone());
    for j in 1..n as usize {
        let p = parent(j).unwrap_or(0);
        let off = offsets.select(1, j as i64).unsqueeze(-1); // [B, 3, 1]
        let pj = &pos[p] + rot[p].matmul(&off).squeeze_dim(-1);
        let rj = rot[p].matmul(&local.select(1, j as i64));
        pos.push(pj);
        rot.push(rj);
    }
    (Tensor::stack(&pos, 1), Tensor::stack(&rot, 1))
}
