//! The task-like motion, its torque law, the faults injected into it, and the supervisor.
//!
//! The motion is a pick-and-place pattern in joint space: from the ready pose reach above A,
//! descend, lift, transfer above B, descend, lift, return. Each segment is a minimum-jerk
//! (quintic) interpolation; the waypoints and segment durations vary per episode seed. The
//! controller is a joint impedance law in torque mode, `tau = K (q_d - q) + D (dq_d - dq) +
//! coriolis` (gains of libfranka's joint impedance example; the robot compensates gravity).

use franka::{Frame, Model, RobotState};
use nalgebra::{SMatrix, SVector, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::observe;

/// The ready pose.
pub const HOME: [f64; 7] = [
    0.0,
    -core::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * core::f64::consts::FRAC_PI_4,
    0.0,
    core::f64::consts::FRAC_PI_2,
    core::f64::consts::FRAC_PI_4,
];
/// Joint stiffness (Nm/rad) and damping (Nm s/rad).
pub const STIFFNESS: [f64; 7] = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0];
pub const DAMPING: [f64; 7] = [50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0];
/// End-effector distance from its planned position (m) at which the supervisor takes over.
pub const TAKEOVER_DISTANCE: f64 = 0.02;
/// How long the supervisor's return to the ready pose takes (s).
pub const RETURN_SECONDS: f64 = 2.5;

type Joints = [f64; 7];

/// The deterministic generator of episode variations.
fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A joint-space path: waypoints joined by minimum-jerk segments.
#[derive(Clone, Debug)]
pub struct Plan {
    points: Vec<Joints>,
    durations: Vec<f64>,
}

fn offset(base: Joints, d: [f64; 7]) -> Joints {
    core::array::from_fn(|i| base[i] + d[i])
}

impl Plan {
    /// The task motion of episode `seed` (about 6.5 s).
    pub fn task(seed: u64) -> Self {
        let mut r = rng(seed);
        let mut jitter = |scale: f64| -> [f64; 7] {
            core::array::from_fn(|i| if i < 4 { r.random_range(-scale..scale) } else { 0.0 })
        };
        let above_a = offset(HOME, [0.45, 0.15, 0.0, 0.10, 0.0, 0.05, 0.0]);
        let above_a = offset(above_a, jitter(0.08));
        let down = [0.0, 0.20, 0.0, 0.25, 0.0, 0.05, 0.0];
        let above_b = offset(HOME, [-0.45, 0.15, 0.0, 0.10, 0.0, 0.05, 0.0]);
        let above_b = offset(above_b, jitter(0.08));
        let points = vec![
            HOME,
            above_a,
            offset(above_a, down),
            above_a,
            above_b,
            offset(above_b, down),
            above_b,
            HOME,
        ];
        let durations = (0..points.len() - 1).map(|_| r.random_range(0.8..1.05)).collect();
        Self { points, durations }
    }

    /// One minimum-jerk segment from `from` to `to` in `seconds` (the move to the ready pose,
    /// and the supervisor's return after a takeover).
    pub fn from_to(from: Joints, to: Joints, seconds: f64) -> Self {
        Self { points: vec![from, to], durations: vec![seconds] }
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        self.durations.iter().sum()
    }

    /// Planned joint positions and velocities at `t` seconds (held at the end).
    pub fn sample(&self, t: f64) -> (Joints, Joints) {
        let mut start = 0.0;
        for (i, &d) in self.durations.iter().enumerate() {
            if t < start + d || i + 1 == self.durations.len() {
                let s = ((t - start) / d).clamp(0.0, 1.0);
                // Minimum jerk: p(s) = 10 s^3 - 15 s^4 + 6 s^5, p'(s) = 30 s^2 (1 - s)^2.
                let p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
                let v = if (0.0..1.0).contains(&s) { 30.0 * s * s * (1.0 - s) * (1.0 - s) / d } else { 0.0 };
                let (a, b) = (self.points[i], self.points[i + 1]);
                return (
                    core::array::from_fn(|j| a[j] + (b[j] - a[j]) * p),
                    core::array::from_fn(|j| (b[j] - a[j]) * v),
                );
            }
            start += d;
        }
        (HOME, [0.0; 7])
    }
}

/// The joint impedance torque law.
pub fn control_law(state: &RobotState, q_d: &Joints, dq_d: &Joints, coriolis: &Joints) -> Joints {
    core::array::from_fn(|i| {
        STIFFNESS[i] * (q_d[i] - state.q[i]) + DAMPING[i] * (dq_d[i] - state.dq[i]) + coriolis[i]
    })
}

/// A fault injected into the world (the controller does not know about it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    None,
    /// An unexpected payload of `mass` kg (beyond the FR3's 3 kg) at the end effector from `start`
    /// s into the episode.
    Payload {
        mass: f64,
        start: f64,
    },
    /// Joint `joint` (0-based) held by a stiff brake from `start` s.
    BlockedJoint {
        joint: usize,
        start: f64,
    },
}

impl Fault {
    pub fn start(&self) -> Option<f64> {
        match *self {
            Fault::None => None,
            Fault::Payload { start, .. } | Fault::BlockedJoint { start, .. } => Some(start),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Fault::None => "none",
            Fault::Payload { .. } => "payload",
            Fault::BlockedJoint { .. } => "blocked-joint",
        }
    }

    /// A random fault of kind `kind` (0 payload, 1 blocked joint) for episode `seed`.
    pub fn random(kind: u64, seed: u64) -> Self {
        let mut r = rng(seed ^ 0xFA17);
        let start = r.random_range(1.5..4.5);
        if kind == 0 {
            Fault::Payload { mass: r.random_range(4.5..7.0), start }
        } else {
            Fault::BlockedJoint { joint: if r.random_bool(0.5) { 1 } else { 3 }, start }
        }
    }
}

/// The active fault's torque: a payload's weight through the end-effector Jacobian
/// (`tau = J^T [0, 0, -m g, 0, 0, 0]`), or a brake holding the blocked joint where it was when
/// the fault began.
pub struct FaultTorque {
    fault: Fault,
    held: Option<f64>,
}

impl FaultTorque {
    pub fn new(fault: Fault) -> Self {
        Self { fault, held: None }
    }

    /// Torque at `t` s into the episode (zero before the fault starts).
    pub fn torque(&mut self, t: f64, state: &RobotState, model: &Model) -> Joints {
        match self.fault {
            Fault::None => [0.0; 7],
            Fault::Payload { start, .. } | Fault::BlockedJoint { start, .. } if t < start => [0.0; 7],
            Fault::Payload { mass, .. } => {
                let j =
                    SMatrix::<f64, 6, 7>::from_column_slice(&model.zero_jacobian(Frame::EndEffector, state));
                let wrench = Vector6::new(0.0, 0.0, -9.81 * mass, 0.0, 0.0, 0.0);
                let tau: SVector<f64, 7> = j.transpose() * wrench;
                core::array::from_fn(|i| tau[i])
            }
            Fault::BlockedJoint { joint, .. } => {
                let held = *self.held.get_or_insert(state.q[joint]);
                let mut tau = [0.0; 7];
                tau[joint] =
                    (-3000.0 * (state.q[joint] - held) - 80.0 * state.dq[joint]).clamp(-150.0, 150.0);
                tau
            }
        }
    }
}

/// End-effector distance (m) between where the arm is and where the plan puts it, both through
/// the robot's kinematic model (so a tool offset the model and the robot state disagree on does
/// not count).
pub fn path_error(state: &RobotState, q_d: &Joints, model: &Model) -> f64 {
    let fk = |q: &Joints| observe::pose(&model.pose_q(Frame::EndEffector, q, &state.F_T_EE, &state.EE_T_K));
    (fk(q_d).translation.vector - fk(&state.q).translation.vector).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_are_smooth_and_start_and_end_at_home() {
        for seed in 0..20 {
            let p = Plan::task(seed);
            assert!((6.0..7.5).contains(&p.duration()), "{}", p.duration());
            let (q0, v0) = p.sample(0.0);
            let (q1, v1) = p.sample(p.duration());
            assert!(q0.iter().chain(&q1).zip(HOME.iter().chain(&HOME)).all(|(a, b)| (a - b).abs() < 1e-12));
            assert!(v0.iter().chain(&v1).all(|v| v.abs() < 1e-9));
            // Finite-difference velocity matches the analytic one; no jumps between segments.
            let mut prev = p.sample(0.0).0;
            let dt = 1e-3;
            let mut t = dt;
            while t < p.duration() {
                let (q, v) = p.sample(t);
                for j in 0..7 {
                    assert!(((q[j] - prev[j]) / dt - v[j]).abs() < 0.02, "seed {seed} t {t} joint {j}");
                    // Below the FR3 joint speed limits (2.62 rad/s for joints 1-4, 5.26 for 5-7).
                    assert!(v[j].abs() < 2.5, "joint speed {}", v[j]);
                }
                prev = q;
                t += dt;
            }
        }
    }
}
