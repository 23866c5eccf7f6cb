//! The peg-insertion task: state, one physics step, the observation.
//!
//! Units are metres and radians; one step is one control tick. The arm is a Cartesian end
//! effector driven by robomimic-style OSC delta actions (see [`ACTION_DIM`]). The peg stands on the
//! table until grasped; the hole is in a block whose top is at [`HOLE_TOP`].
//!
//! Failure modes, each the end of a build-up over several steps:
//! - **Slip** (`Failure::Dropped`): while the peg is held, moving faster than [`V_SAFE`],
//!   accelerating harder than [`A_SAFE`] or tilting the hand beyond [`TILT_SAFE`] is *stress*.
//!   Stress lowers the grasp quality `q` (never recovers) and slides the peg out of the fingers
//!   (offset `slip` grows, faster the worse the grasp). The peg falls when `slip > SLIP_DROP` or
//!   `q < Q_DROP`, or when the gripper opens outside the hole.
//! - **Jam** (`Failure::Jammed`): pressing the peg down onto the block top (misaligned approach,
//!   lateral error above [`CLEARANCE`]) or onto the table, or pushing a tilted peg down inside the
//!   hole, raises the jam level; lifting or not pushing lets it decay. At 1 the peg is wedged.
//! - **Drift** (`Failure::OutOfWorkspace`): leaving the workspace box.
//! - **Timeout**: the horizon ends first.

use rand::Rng;

/// Action: `[dx, dy, dz, droll, dpitch, dyaw, gripper]`, each in `[-1, 1]` (clipped), like
/// robomimic OSC deltas. Position deltas are scaled by [`POS_SCALE`], rotation deltas by
/// [`ROT_SCALE`]; gripper `+1` closes, `-1` opens (robosuite convention).
pub const ACTION_DIM: usize = 7;
/// Metres per step at a position action of 1.
pub const POS_SCALE: f32 = 0.02;
/// Radians per step at a rotation action of 1.
pub const ROT_SCALE: f32 = 0.08;
/// Change of the gripper opening (0 closed .. 1 open) per step at a gripper action of 1.
pub const GRIP_RATE: f32 = 0.25;

/// Peg length from the grasp point to the tip.
pub const PEG_LEN: f32 = 0.08;
/// Height of the block's top face (the hole's mouth).
pub const HOLE_TOP: f32 = 0.05;
/// Radius of the block around the hole.
pub const BLOCK_RADIUS: f32 = 0.05;
/// Lateral tip error that still enters the hole.
pub const CLEARANCE: f32 = 0.005;
/// Insertion depth that counts as success (the hole is deeper).
pub const SUCCESS_DEPTH: f32 = 0.03;
/// Safe hand speed (m/step) with a peg held.
pub const V_SAFE: f32 = 0.014;
/// Safe change of hand velocity per step.
pub const A_SAFE: f32 = 0.008;
/// Safe hand tilt with a peg held (rad).
pub const TILT_SAFE: f32 = 0.15;
/// Peg falls when it has slid this far.
pub const SLIP_DROP: f32 = 0.03;
/// Peg falls below this grasp quality.
pub const Q_DROP: f32 = 0.25;
/// Peg tilt inside the hole above which pushing down jams.
pub const TILT_HOLE: f32 = 0.06;
/// Workspace half-width in x and y, and the ceiling.
pub const WORKSPACE_XY: f32 = 0.35;
pub const WORKSPACE_Z: f32 = 0.45;
/// Default horizon (steps).
pub const HORIZON: usize = 300;

/// Observation keys in concatenation order, with their widths (robosuite-like names).
///
/// - `robot0_eef_pos`: hand position.
/// - `robot0_eef_quat`: hand orientation, quaternion `(x, y, z, w)` from roll-pitch-yaw.
/// - `robot0_eef_vel`: hand velocity (m/step).
/// - `robot0_gripper_qpos`: finger positions `(+o, -o)`, `o = 0.04 * opening`.
/// - `object`: peg tip position (3), peg tip relative to the hand (3), peg tilt (roll, pitch) (2),
///   hole mouth position (3), hole mouth relative to the peg tip (3).
pub const OBS_KEYS: [(&str, usize); 5] = [
    ("robot0_eef_pos", 3),
    ("robot0_eef_quat", 4),
    ("robot0_eef_vel", 3),
    ("robot0_gripper_qpos", 2),
    ("object", 14),
];
/// Width of the concatenated observation.
pub const OBS_DIM: usize = 26;

/// How an episode ended badly.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Failure {
    Dropped,
    Jammed,
    OutOfWorkspace,
    Timeout,
}

/// Episode status after a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    Running,
    Success,
    Failed(Failure),
}

/// The full (privileged) simulator state. The observation shows part of it; grasp quality and
/// the jam level are hidden (their effects, slip and stalled motion, are visible).
#[derive(Clone, Debug, PartialEq)]
pub struct State {
    pub eef: [f32; 3],
    /// Roll, pitch, yaw of the hand.
    pub rpy: [f32; 3],
    /// Hand velocity of the last step.
    pub vel: [f32; 3],
    /// Gripper opening, 0 closed .. 1 open.
    pub opening: f32,
    pub grasped: bool,
    /// Peg grasp point (its top) while it stands on the table.
    pub peg_rest: [f32; 3],
    /// Grasp quality 0..1 (hidden).
    pub quality: f32,
    /// How far the peg has slid out of the fingers.
    pub slip: f32,
    /// Peg swing in the hand (roll, pitch), added to the hand's tilt.
    pub swing: [f32; 2],
    /// Hole mouth (x, y, HOLE_TOP).
    pub hole: [f32; 3],
    /// Whether the tip entered the hole (it stays in until lifted out).
    pub in_hole: bool,
    /// Jam level 0..1 (hidden).
    pub jam: f32,
    /// Slip stress of the last step (for the supervisor's moving average).
    pub stress: f32,
    pub steps: usize,
    pub status: Status,
}

fn norm2(v: [f32; 2]) -> f32 {
    nalgebra::Vector2::from(v).norm()
}

impl State {
    /// A fresh episode: peg and hole placed at random, hand above the table, gripper open.
    pub fn reset<R: Rng>(rng: &mut R) -> State {
        let peg = [rng.random_range(-0.16..-0.06), rng.random_range(-0.14..0.14), PEG_LEN];
        let hole = [rng.random_range(0.06..0.18), rng.random_range(-0.14..0.14), HOLE_TOP];
        State {
            eef: [rng.random_range(-0.03..0.03), rng.random_range(-0.03..0.03), rng.random_range(0.18..0.22)],
            rpy: [0.0; 3],
            vel: [0.0; 3],
            opening: 1.0,
            grasped: false,
            peg_rest: peg,
            quality: 0.0,
            slip: 0.0,
            swing: [0.0; 2],
            hole,
            in_hole: false,
            jam: 0.0,
            stress: 0.0,
            steps: 0,
            status: Status::Running,
        }
    }

    /// Peg tilt (roll, pitch): the hand's tilt plus the swing in the hand.
    pub fn peg_tilt(&self) -> [f32; 2] {
        if self.grasped { [self.rpy[0] + self.swing[0], self.rpy[1] + self.swing[1]] } else { [0.0, 0.0] }
    }

    /// Peg tip position.
    pub fn tip(&self) -> [f32; 3] {
        if !self.grasped {
            let p = self.peg_rest;
            return [p[0], p[1], p[2] - PEG_LEN];
        }
        let [r, p] = self.peg_tilt();
        let len = PEG_LEN + self.slip;
        // Axis from tip to grasp point, small-angle form of the tilted rod.
        let axis = [p.sin(), -r.sin(), (r.cos() * p.cos()).max(0.5)];
        [self.eef[0] - len * axis[0], self.eef[1] - len * axis[1], self.eef[2] - len * axis[2]]
    }

    /// Lateral tip error to the hole (hole minus tip).
    pub fn hole_error(&self) -> [f32; 2] {
        let t = self.tip();
        [self.hole[0] - t[0], self.hole[1] - t[1]]
    }

    /// Insertion depth (0 outside the hole).
    pub fn depth(&self) -> f32 {
        if self.in_hole { (HOLE_TOP - self.tip()[2]).max(0.0) } else { 0.0 }
    }

    /// Magnitude of the peg's tilt.
    pub fn tilt(&self) -> f32 {
        norm2(self.peg_tilt())
    }

    /// Apply one action. Does nothing once the episode has ended. Cost: a few dozen flops.
    pub fn step(&mut self, action: &[f32], horizon: usize) {
        if self.status != Status::Running {
            return;
        }
        let a = |i: usize| action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0);
        let a = |i: usize| if a(i).is_finite() { a(i) } else { 0.0 };
        // Hand: first-order lag between command and motion.
        let prev = self.vel;
        let mut vel = [0.0; 3];
        for (i, v) in vel.iter_mut().enumerate() {
            *v = 0.6 * a(i) * POS_SCALE + 0.4 * prev[i];
        }
        for i in 0..3 {
            self.rpy[i] += a(3 + i) * ROT_SCALE;
        }
        self.opening = (self.opening - a(6) * GRIP_RATE).clamp(0.0, 1.0);

        let before = self.eef;
        let prev_tip = self.tip();
        for i in 0..3 {
            self.eef[i] += vel[i];
        }

        if self.grasped {
            // Slip stress from speed, acceleration and hand tilt.
            let speed = (vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2]).sqrt();
            let dv = [vel[0] - prev[0], vel[1] - prev[1], vel[2] - prev[2]];
            let accel = (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]).sqrt();
            let tilt = norm2([self.rpy[0], self.rpy[1]]);
            let stress = (speed - V_SAFE).max(0.0) / V_SAFE
                + (accel - A_SAFE).max(0.0) / A_SAFE
                + (tilt - TILT_SAFE).max(0.0) / TILT_SAFE;
            self.stress = stress;
            if !self.in_hole {
                self.quality -= 0.03 * stress;
                self.slip += 0.003 * stress * (1.6 - self.quality);
                // The peg swings against lateral acceleration, more in a poor grasp.
                let k = 3.0 * (1.2 - self.quality);
                self.swing[0] = 0.9 * self.swing[0] - k * dv[1];
                self.swing[1] = 0.9 * self.swing[1] + k * dv[0];
            }

            // Contact of the tip with the block, the hole and the table.
            let mut tip = self.tip();
            let e = norm2(self.hole_error());
            let on_block = e < BLOCK_RADIUS;
            let floor = if on_block { HOLE_TOP } else { 0.0 };
            let mut pushing = 0.0f32;
            if !self.in_hole && on_block && tip[2] < HOLE_TOP && e <= CLEARANCE {
                self.in_hole = true;
            }
            if self.in_hole {
                // Walls keep the tip within the clearance; pushing sideways or a tilted peg
                // downwards wedges it.
                if e > CLEARANCE {
                    let s = (e - CLEARANCE) / e;
                    let he = self.hole_error();
                    self.eef[0] += he[0] * s;
                    self.eef[1] += he[1] * s;
                    self.jam += (e - CLEARANCE) / 0.03;
                }
                let down = (before[2] - self.eef[2]).max(0.0);
                self.jam += (self.tilt() - TILT_HOLE).max(0.0) * down / 0.004 * 0.3;
                tip = self.tip();
                if tip[2] > HOLE_TOP + 0.002 {
                    self.in_hole = false;
                }
                // The hole's bottom.
                if HOLE_TOP - tip[2] > 0.045 {
                    self.eef[2] += HOLE_TOP - tip[2] - 0.045;
                }
            } else if tip[2] < floor {
                let was_over = norm2([self.hole[0] - prev_tip[0], self.hole[1] - prev_tip[1]]) < BLOCK_RADIUS;
                if on_block && !was_over && prev_tip[2] < HOLE_TOP {
                    // Ran into the block's side: the hand stops, the peg is knocked.
                    self.eef[0] = before[0];
                    self.eef[1] = before[1];
                    self.jam += 0.4;
                } else {
                    // Pressing on the block top (misaligned approach) or the table.
                    pushing = floor - tip[2];
                    self.eef[2] += pushing;
                }
            }
            self.jam += pushing / 0.02;
            if pushing == 0.0 {
                let lifting = self.eef[2] - before[2] > 0.002;
                self.jam *= if lifting { 0.7 } else { 0.9 };
            }
            self.jam = self.jam.max(0.0);
            if self.opening > 0.5 {
                self.grasped = false;
                self.status = if self.in_hole && self.depth() >= SUCCESS_DEPTH {
                    Status::Success
                } else {
                    Status::Failed(Failure::Dropped)
                };
            }
        } else {
            self.stress = 0.0;
            // Fingers cannot go through the table or the standing peg's top.
            self.eef[2] = self.eef[2].max(0.01);
            let p = self.peg_rest;
            let near = norm2([self.eef[0] - p[0], self.eef[1] - p[1]]);
            if near < 0.015 && self.opening < 0.4 && (self.eef[2] - p[2]).abs() < 0.012 {
                self.grasped = true;
                self.quality =
                    (1.0 - near / 0.03 - (self.eef[2] - p[2]).abs() / 0.03 - self.rpy[2].abs() / 0.5)
                        .clamp(0.3, 1.0);
                self.slip = 0.0;
                self.swing = [0.0; 2];
            }
        }
        // The motion the hand actually made (contacts included).
        for i in 0..3 {
            self.vel[i] = self.eef[i] - before[i];
        }
        self.steps += 1;

        if self.status == Status::Running {
            self.status = if self.grasped && (self.slip > SLIP_DROP || self.quality < Q_DROP) {
                self.grasped = false;
                Status::Failed(Failure::Dropped)
            } else if self.jam >= 1.0 {
                Status::Failed(Failure::Jammed)
            } else if self.eef[0].abs() > WORKSPACE_XY
                || self.eef[1].abs() > WORKSPACE_XY
                || self.eef[2] > WORKSPACE_Z
            {
                Status::Failed(Failure::OutOfWorkspace)
            } else if self.grasped && self.in_hole && self.depth() >= SUCCESS_DEPTH && self.tilt() < 0.1 {
                Status::Success
            } else if self.steps >= horizon {
                Status::Failed(Failure::Timeout)
            } else {
                Status::Running
            };
        }
    }

    /// Write the observation (layout [`OBS_KEYS`]) into `out` (length [`OBS_DIM`]).
    pub fn observe(&self, out: &mut [f32]) {
        let [r, p, y] = self.rpy;
        let (sr, cr) = (r / 2.0).sin_cos();
        let (sp, cp) = (p / 2.0).sin_cos();
        let (sy, cy) = (y / 2.0).sin_cos();
        let quat = [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ];
        let tip = self.tip();
        let tilt = self.peg_tilt();
        let o = 0.04 * self.opening;
        let mut i = 0;
        let mut put = |vals: &[f32]| {
            out[i..i + vals.len()].copy_from_slice(vals);
            i += vals.len();
        };
        put(&self.eef);
        put(&quat);
        put(&self.vel);
        put(&[o, -o]);
        put(&tip);
        put(&[tip[0] - self.eef[0], tip[1] - self.eef[1], tip[2] - self.eef[2]]);
        put(&tilt);
        put(&self.hole);
        put(&[self.hole[0] - tip[0], self.hole[1] - tip[1], self.hole[2] - tip[2]]);
    }

    pub fn observation(&self) -> Vec<f32> {
        let mut v = vec![0.0; OBS_DIM];
        self.observe(&mut v);
        v
    }
}

/// What a controller sees, decoded from an observation (so that policies can be plain functions
/// of the observation) or taken from the state (the supervisor, who also knows the jam level).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    pub eef: [f32; 3],
    pub rpy: [f32; 3],
    pub opening: f32,
    pub tip: [f32; 3],
    pub peg_tilt: [f32; 2],
    pub hole: [f32; 3],
    pub grasped: bool,
    /// Jam level if known (the supervisor), else 0.
    pub jam: f32,
}

impl View {
    pub fn of_state(s: &State) -> View {
        View {
            eef: s.eef,
            rpy: s.rpy,
            opening: s.opening,
            tip: s.tip(),
            peg_tilt: s.peg_tilt(),
            hole: s.hole,
            grasped: s.grasped,
            jam: s.jam,
        }
    }

    /// Decode an observation of layout [`OBS_KEYS`]. `None` if it is too short.
    pub fn of_observation(o: &[f32]) -> Option<View> {
        if o.len() < OBS_DIM {
            return None;
        }
        let [x, y, z, w] = [o[3], o[4], o[5], o[6]];
        let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        let opening = o[10] / 0.04;
        let rel = [o[15], o[16], o[17]];
        // Held: fingers closed and the tip hanging at about a peg length below the hand.
        let hanging = (-rel[2] - PEG_LEN) > -0.01 && (rel[0].abs() + rel[1].abs()) < 0.05;
        Some(View {
            eef: [o[0], o[1], o[2]],
            rpy: [roll, pitch, yaw],
            opening,
            tip: [o[12], o[13], o[14]],
            peg_tilt: [o[18], o[19]],
            hole: [o[20], o[21], o[22]],
            grasped: opening < 0.4 && hanging,
            jam: 0.0,
        })
    }
}
