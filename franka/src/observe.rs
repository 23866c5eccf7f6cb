//! What the monitor sees of the robot: the observation (end-effector pose, joint positions and
//! velocities, from the robot state) and the action (the torques the controller commands).

use franka::RobotState;
use nalgebra::{Isometry3, Matrix4, Rotation3, Translation3, UnitQuaternion};

/// Observation keys in concatenation order (sorted, as the host tools read HDF5 keys).
pub const OBS_KEYS: [(&str, usize); 4] =
    [("eef_pos", 3), ("eef_quat", 4), ("joint_pos", 7), ("joint_vel", 7)];
/// Observation width (the sum of [`OBS_KEYS`]).
pub const OBS_DIM: usize = 21;
/// Action width: one commanded torque per joint.
pub const ACTION_DIM: usize = 7;

/// A column-major 4x4 homogeneous transform (libfranka's `O_T_EE` layout) as an isometry.
pub fn pose(t: &[f64; 16]) -> Isometry3<f64> {
    let m = Matrix4::from_column_slice(t);
    let r = Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// `[x, y, z, w]` with the sign fixed so that `x >= 0`: `q` and `-q` are one rotation, and the
/// FR3's tool-down poses keep `x` far from zero, so this never flips along a motion.
pub fn quat_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.coords; // nalgebra stores [i, j, k, w]
    let s = if c[0] < 0.0 { -1.0 } else { 1.0 };
    [s * c[0], s * c[1], s * c[2], s * c[3]]
}

/// The observation of `state` in [`OBS_KEYS`] order.
pub fn observation(state: &RobotState, out: &mut [f32; OBS_DIM]) {
    let ee = pose(&state.O_T_EE);
    let t = ee.translation.vector;
    let q = quat_xyzw(&ee.rotation);
    let parts = [t[0], t[1], t[2]].into_iter().chain(q).chain(state.q).chain(state.dq);
    for (o, v) in out.iter_mut().zip(parts) {
        *o = v as f32;
    }
}

/// The action: the controller's commanded torques (without any injected fault torque).
pub fn action(tau: &[f64; 7], out: &mut [f32; ACTION_DIM]) {
    for (o, &v) in out.iter_mut().zip(tau) {
        *o = v as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_reads_column_major_transforms() {
        // A rotation of pi about x (tool down) and a translation.
        let t = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.3, -0.1, 0.5, 1.0];
        let p = pose(&t);
        assert!((p.translation.vector - nalgebra::Vector3::new(0.3, -0.1, 0.5)).norm() < 1e-12);
        let q = quat_xyzw(&p.rotation);
        assert!((q[0] - 1.0).abs() < 1e-12 && q[3].abs() < 1e-12, "{q:?}");
        // The same rotation with the quaternion's other sign gives the same key.
        let neg = UnitQuaternion::new_unchecked(-p.rotation.into_inner());
        assert_eq!(quat_xyzw(&neg), q);
    }
}
