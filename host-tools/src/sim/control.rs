//! The scripted controllers: the expert, the flawed robot policy and the supervisor's rules.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::task::{
    ACTION_DIM, CLEARANCE, HOLE_TOP, PEG_LEN, POS_SCALE, ROT_SCALE, SLIP_DROP, State, V_SAFE, View,
};

/// Standard normal draw (Box-Muller; rand 0.9 has no normal distribution without rand_distr).
pub(crate) fn normal<R: Rng>(rng: &mut R) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Expert tuning. The defaults stay below every slip threshold and insert aligned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpertParams {
    /// Transport speed (m/step); [`V_SAFE`] is the slip threshold.
    pub speed: f32,
    /// Descent speed inside the insertion (m/step).
    pub insert_speed: f32,
    /// Tip alignment error accepted before descending.
    pub align_tol: f32,
    /// Gain of the orientation correction (1 = cancel the tilt in one step).
    pub level_gain: f32,
}

impl Default for ExpertParams {
    fn default() -> Self {
        ExpertParams { speed: 0.011, insert_speed: 0.004, align_tol: 0.0025, level_gain: 0.8 }
    }
}

/// `v` scaled down to length `max` if it is longer (the same bits as the plain-array form:
/// nalgebra's norm sums the squares in order, and `* max / n` rounds as `x * max / n`).
fn clamp_norm(v: [f32; 3], max: f32) -> [f32; 3] {
    let v = nalgebra::Vector3::from(v);
    let n = v.norm();
    if n > max && n > 0.0 { (v * max / n).into() } else { v.into() }
}

/// The expert's action for a view, with an offset `aim` added to the hole position it aims at
/// (zero for the expert; the robot's bias) and no noise. Phases follow from the view alone, so the
/// expert can take over in any state: reach above the peg, descend, close, lift, carry above the
/// hole, align the tip, descend slowly, back off when jammed.
pub fn expert_action(v: &View, p: &ExpertParams, aim: [f32; 2]) -> [f32; ACTION_DIM] {
    let mut delta;
    let mut grip = -1.0;
    let mut speed = p.speed;
    if !v.grasped {
        // The peg's grasp point is a peg length above its tip.
        let top = [v.tip[0], v.tip[1], v.tip[2] + PEG_LEN];
        let dxy = [top[0] - v.eef[0], top[1] - v.eef[1]];
        let far = (dxy[0] * dxy[0] + dxy[1] * dxy[1]).sqrt();
        if far > 0.006 {
            let hover = top[2] + 0.05;
            delta = if v.eef[2] < top[2] + 0.03 {
                [0.0, 0.0, hover - v.eef[2]]
            } else {
                [dxy[0], dxy[1], hover - v.eef[2]]
            };
        } else {
            delta = [dxy[0], dxy[1], top[2] - v.eef[2]];
            if (v.eef[2] - top[2]).abs() < 0.008 {
                grip = 1.0;
                delta = [dxy[0], dxy[1], 0.0];
            }
        }
    } else {
        grip = 1.0;
        let goal = [v.hole[0] + aim[0], v.hole[1] + aim[1]];
        let e = [goal[0] - v.tip[0], goal[1] - v.tip[1]];
        let err = (e[0] * e[0] + e[1] * e[1]).sqrt();
        let tip_above = v.tip[2] - HOLE_TOP;
        // In the hole: the tip is below the mouth and within the clearance of the (true) hole.
        let hx = [v.hole[0] - v.tip[0], v.hole[1] - v.tip[1]];
        let in_hole = tip_above < 0.0 && (hx[0] * hx[0] + hx[1] * hx[1]).sqrt() < 1.5 * CLEARANCE;
        let carry = v.eef[2] + (0.04 - tip_above);
        if v.jam > 0.2 {
            delta = [0.0, 0.0, 0.01];
        } else if in_hole {
            // Keep centred, go down.
            delta = [e[0], e[1], -p.insert_speed];
            speed = p.insert_speed * 1.5;
        } else if err > p.align_tol {
            if tip_above < 0.02 && err > CLEARANCE {
                // Too low to move sideways (table, block): rise first.
                delta = [0.0, 0.0, carry - v.eef[2]];
            } else {
                let z = if err > 0.03 { carry - v.eef[2] } else { 0.0 };
                delta = [e[0], e[1], z];
                if err < 0.02 {
                    speed = p.insert_speed * 1.5;
                }
            }
        } else {
            delta = [e[0], e[1], -p.insert_speed];
            speed = p.insert_speed * 1.5;
        }
    }
    let d = clamp_norm(delta, speed);
    // Keep the peg upright: cancel the peg's tilt with the hand, yaw back to 0.
    let (roll, pitch) = if v.grasped { (v.peg_tilt[0], v.peg_tilt[1]) } else { (v.rpy[0], v.rpy[1]) };
    [
        d[0] / POS_SCALE,
        d[1] / POS_SCALE,
        d[2] / POS_SCALE,
        (-roll * p.level_gain / ROT_SCALE).clamp(-1.0, 1.0),
        (-pitch * p.level_gain / ROT_SCALE).clamp(-1.0, 1.0),
        (-v.rpy[2] * p.level_gain / ROT_SCALE).clamp(-1.0, 1.0),
        grip,
    ]
}

/// Add Gaussian noise of standard deviation `sigma` to the arm dimensions (not the gripper).
pub fn add_noise<R: Rng>(a: &mut [f32; ACTION_DIM], sigma: f32, rng: &mut R) {
    if sigma > 0.0 {
        for x in &mut a[..6] {
            *x = (*x + sigma * normal(rng)).clamp(-1.0, 1.0);
        }
    }
}

/// The flaws of one robot-policy episode, drawn from the episode seed. Each flaw leads into one
/// failure mode over several steps; an episode may have none, one or several.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotFlaws {
    /// Transport speed multiplier (above about 1.3 the hand exceeds [`V_SAFE`]: slip).
    pub speed_gain: f32,
    /// Constant aim offset at the hole (above [`CLEARANCE`]: a misaligned, jamming insertion).
    pub aim_bias: [f32; 2],
    /// Aim offset growth per step once the peg is held (a slow drift off the path).
    pub drift: [f32; 2],
    /// Tilt the hand picks up per step while carrying (roll, pitch), with a weak correction.
    pub tilt_drift: [f32; 2],
    /// Action smoothing: `a = lag * previous + (1 - lag) * new` (overshoot, late corrections).
    pub lag: f32,
    /// Action noise.
    pub noise: f32,
}

impl RobotFlaws {
    /// No flaws: the robot policy is the expert with a little noise.
    pub fn none() -> Self {
        RobotFlaws {
            speed_gain: 1.0,
            aim_bias: [0.0; 2],
            drift: [0.0; 2],
            tilt_drift: [0.0; 2],
            lag: 0.0,
            noise: 0.05,
        }
    }

    /// Draw the flaws of one episode. About a third of episodes get each flaw.
    pub fn sample<R: Rng>(rng: &mut R) -> Self {
        let mut f = RobotFlaws::none();
        let dir = |rng: &mut R| {
            let t: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            [t.cos(), t.sin()]
        };
        if rng.random_bool(0.35) {
            f.speed_gain = rng.random_range(1.5..2.4);
        }
        if rng.random_bool(0.35) {
            let d = dir(rng);
            let m = rng.random_range(0.006..0.014);
            f.aim_bias = [d[0] * m, d[1] * m];
        }
        if rng.random_bool(0.2) {
            let d = dir(rng);
            let m = rng.random_range(0.0002..0.0006);
            f.drift = [d[0] * m, d[1] * m];
        }
        if rng.random_bool(0.3) {
            let d = dir(rng);
            let m = rng.random_range(0.012..0.025);
            f.tilt_drift = [d[0] * m, d[1] * m];
        }
        f.lag = rng.random_range(0.0..0.5);
        f.noise = rng.random_range(0.03..0.12);
        f
    }
}

/// The built-in "robot policy": the expert run on the observation with [`RobotFlaws`]. It is a
/// plain function of the observation sequence (plus its seeded noise), so a learned policy can
/// imitate it; it fails in the task's failure modes when its flaws bite.
#[derive(Clone, Debug)]
pub struct ScriptedRobot {
    pub flaws: RobotFlaws,
    params: ExpertParams,
    prev: [f32; ACTION_DIM],
    held_steps: usize,
    tilt: [f32; 2],
    rng: ChaCha8Rng,
}

impl ScriptedRobot {
    pub fn new(flaws: RobotFlaws, rng: ChaCha8Rng) -> Self {
        ScriptedRobot {
            flaws,
            params: ExpertParams::default(),
            prev: [0.0; ACTION_DIM],
            held_steps: 0,
            tilt: [0.0; 2],
            rng,
        }
    }

    /// The action for one observation (layout `task::OBS_KEYS`).
    pub fn act(&mut self, obs: &[f32]) -> [f32; ACTION_DIM] {
        let Some(v) = View::of_observation(obs) else { return [0.0; ACTION_DIM] };
        let f = self.flaws;
        let mut p = self.params;
        p.speed *= f.speed_gain;
        p.insert_speed *= f.speed_gain.sqrt();
        // The robot believes its hand is level when it has drifted by `tilt`.
        if v.grasped {
            self.held_steps += 1;
            for i in 0..2 {
                self.tilt[i] += f.tilt_drift[i];
            }
        }
        let mut view = v;
        view.peg_tilt = [v.peg_tilt[0] - self.tilt[0], v.peg_tilt[1] - self.tilt[1]];
        let n = self.held_steps as f32;
        let aim = [f.aim_bias[0] + f.drift[0] * n, f.aim_bias[1] + f.drift[1] * n];
        let mut a = expert_action(&view, &p, aim);
        // Weak orientation correction: the tilt builds up.
        a[3] *= 0.5;
        a[4] *= 0.5;
        add_noise(&mut a, f.noise, &mut self.rng);
        for i in 0..6 {
            a[i] = f.lag * self.prev[i] + (1.0 - f.lag) * a[i];
        }
        self.prev = a;
        a
    }
}

/// The supervisor's rules: a scripted "human" watching the privileged state.
///
/// It flags risk each step when any of these holds:
/// 1. **Slip**: the peg is held outside the hole and either the slip stress (speed over
///    `V_SAFE`, acceleration, tilt) averaged over the last 3 steps exceeds `slip_stress`, or
///    the peg has slid more than `slip_frac * SLIP_DROP`.
/// 2. **Jam**: the jam level exceeds `jam_level`, or the held peg's tip is within
///    `approach_height` above the block top, over the block, off the hole by more than
///    `CLEARANCE`, and moving down (a misaligned insertion about to press on the block).
/// 3. **Tilt**: the peg tilts more than `tilt`.
/// 4. **Drift**: the hand is outside the inner workspace box `|x|, |y| <= drift_xy`.
///
/// It takes over when risk is flagged on `reaction` consecutive robot steps (a human's reaction
/// time, which also makes the pre-intervention window contain the build-up). In control it runs the
/// expert (with `noise`) for at least `min_takeover` steps and until no risk has been flagged for
/// `clear` consecutive steps and the hand is at rest (speed below `V_SAFE / 2`) and it is not in
/// the middle of an insertion (held peg's tip less than `insertion_zone` above the block top, over
/// the block: a human who took over an insertion finishes it), at most `max_takeover` steps; then
/// it hands back to the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupervisorRules {
    pub slip_stress: f32,
    pub slip_frac: f32,
    pub jam_level: f32,
    pub approach_height: f32,
    pub tilt: f32,
    pub drift_xy: f32,
    pub reaction: usize,
    pub min_takeover: usize,
    pub clear: usize,
    pub max_takeover: usize,
    pub insertion_zone: f32,
    pub noise: f32,
}

impl Default for SupervisorRules {
    fn default() -> Self {
        SupervisorRules {
            slip_stress: 0.25,
            slip_frac: 0.4,
            jam_level: 0.25,
            approach_height: 0.012,
            tilt: 0.2,
            drift_xy: 0.28,
            reaction: 2,
            min_takeover: 12,
            clear: 5,
            max_takeover: 80,
            insertion_zone: 0.03,
            noise: 0.02,
        }
    }
}

/// Which rule flagged risk (for analysis and tests).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Risk {
    Slip,
    Jam,
    Tilt,
    Drift,
}

impl SupervisorRules {
    /// The first rule that flags risk in `s`, given the slip stress of the last 3 steps.
    pub fn risk(&self, s: &State, stress_avg: f32) -> Option<Risk> {
        if s.grasped && !s.in_hole && (stress_avg > self.slip_stress || s.slip > self.slip_frac * SLIP_DROP) {
            return Some(Risk::Slip);
        }
        if s.grasped {
            let tip = s.tip();
            let he = s.hole_error();
            let e = (he[0] * he[0] + he[1] * he[1]).sqrt();
            let approaching = !s.in_hole
                && tip[2] - HOLE_TOP < self.approach_height
                && e < super::task::BLOCK_RADIUS
                && e > CLEARANCE
                && s.vel[2] < -0.0005;
            if s.jam > self.jam_level || approaching {
                return Some(Risk::Jam);
            }
            if s.tilt() > self.tilt {
                return Some(Risk::Tilt);
            }
        }
        if s.eef[0].abs() > self.drift_xy || s.eef[1].abs() > self.drift_xy {
            return Some(Risk::Drift);
        }
        None
    }
}

/// The supervisor's state machine (see [`SupervisorRules`]).
#[derive(Clone, Debug)]
pub struct Supervisor {
    pub rules: SupervisorRules,
    stress: [f32; 3],
    flagged: usize,
    in_control: usize,
    quiet: usize,
}

impl Supervisor {
    pub fn new(rules: SupervisorRules) -> Self {
        Supervisor { rules, stress: [0.0; 3], flagged: 0, in_control: 0, quiet: 0 }
    }

    /// Whether the supervisor is in control.
    pub fn in_control(&self) -> bool {
        self.in_control > 0
    }

    fn observe(&mut self, s: &State) -> Option<Risk> {
        self.stress = [self.stress[1], self.stress[2], s.stress];
        let avg = self.stress.iter().sum::<f32>() / 3.0;
        self.rules.risk(s, avg)
    }

    /// Watch one state while the robot is in control; `true` when it takes over now.
    pub fn watch(&mut self, s: &State) -> bool {
        if self.observe(s).is_some() {
            self.flagged += 1
        } else {
            self.flagged = 0
        }
        if self.flagged >= self.rules.reaction {
            self.take_over();
            true
        } else {
            false
        }
    }

    /// Not watching this step: a streak of flagged steps is broken (nobody saw it). The recent
    /// motion (the slip-stress average) stays current, as a glance at the robot would show it, so
    /// that watching every step is exactly full supervision.
    pub fn look_away(&mut self, s: &State) {
        let _ = self.observe(s);
        self.flagged = 0;
    }

    /// Take over now (the rules fired, or a monitor asked for help).
    pub fn take_over(&mut self) {
        self.in_control = 1;
        self.quiet = 0;
        self.flagged = 0;
    }

    /// The supervisor's action in control, and whether it keeps control after this step.
    pub fn control<R: Rng>(&mut self, s: &State, rng: &mut R) -> ([f32; ACTION_DIM], bool) {
        let risk = self.observe(s);
        if risk.is_some() {
            self.quiet = 0
        } else {
            self.quiet += 1
        }
        let mut a = expert_action(&View::of_state(s), &ExpertParams::default(), [0.0; 2]);
        add_noise(&mut a, self.rules.noise, rng);
        let speed = (s.vel[0] * s.vel[0] + s.vel[1] * s.vel[1] + s.vel[2] * s.vel[2]).sqrt();
        // A started insertion is finished by the supervisor, not handed back half-way.
        let he = s.hole_error();
        let inserting = s.grasped
            && s.tip()[2] - HOLE_TOP < self.rules.insertion_zone
            && (he[0] * he[0] + he[1] * he[1]).sqrt() < super::task::BLOCK_RADIUS;
        let done = self.in_control >= self.rules.max_takeover
            || (self.in_control >= self.rules.min_takeover
                && self.quiet >= self.rules.clear
                && speed < V_SAFE / 2.0
                && !inserting);
        if done {
            self.in_control = 0;
            self.stress = [0.0; 3];
        } else {
            self.in_control += 1;
        }
        (a, !done)
    }
}
