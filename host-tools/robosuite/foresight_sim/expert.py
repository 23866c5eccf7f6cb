"""A scripted expert for robosuite's NutAssemblySquare that reads the simulator's ground truth.

It picks the square nut up by its handle, carries it above the square peg, turns it square to
the peg and level (a nut gripped off its balance point hangs tilted in the fingers, and a tilted
nut jams on the peg's top), lowers it and lets go. Every decision follows from the current state
(plus a short grasp timer), so the expert can take over in any state a learned robot leaves it
in: with the nut on the table it grasps again, and a grasp that slips sends it back to the
approach.

Actions are robosuite's OSC_POSE deltas (BASIC composite controller, Panda): ``[dx, dy, dz, dax,
day, daz, grip]`` in [-1, 1]; 1 is 5 cm of translation or 0.5 rad of rotation per step, grip 1
closes.
"""

import numpy as np

POS_UNIT = 0.05  # metres per unit action (the controller's output_max)
ROT_UNIT = 0.5  # radians per unit action
CLEAR_Z = 1.02  # carrying height of the hand (the peg's top is at about 0.95)


def wrap(a, period):
    """``a`` wrapped into ``[-period / 2, period / 2)``."""
    return (a + period / 2) % period - period / 2


def yaw_of_quat(q):
    """Yaw of an ``(x, y, z, w)`` quaternion's x axis about world z."""
    x, y, z, w = q
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Scene:
    """What the expert and the supervisor read from the simulator in one step."""

    def __init__(self, env):
        sim = env.sim
        nut = env.nuts[0]
        self.eef = np.array(sim.data.site_xpos[env.robots[0].eef_site_id["right"]])
        rot = np.array(sim.data.site_xmat[env.robots[0].eef_site_id["right"]]).reshape(3, 3)
        self.eef_yaw = np.arctan2(rot[1, 0], rot[0, 0])
        self.eef_tilt = np.arccos(np.clip(-rot[2, 2], -1.0, 1.0))
        self.eef_axis = rot[:, 2]  # the fingers' pointing direction (down when upright)
        self.handle = np.array(sim.data.site_xpos[sim.model.site_name2id(nut.important_sites["handle"])])
        body = sim.model.body_name2id(nut.root_body)
        self.nut = np.array(sim.data.body_xpos[body])
        quat_wxyz = np.array(sim.data.body_xquat[body])
        self.nut_quat = np.array([quat_wxyz[1], quat_wxyz[2], quat_wxyz[3], quat_wxyz[0]])
        self.nut_yaw = yaw_of_quat(self.nut_quat)
        zaxis = 1 - 2 * (self.nut_quat[0] ** 2 + self.nut_quat[1] ** 2)
        self.nut_tilt = np.arccos(np.clip(zaxis, -1.0, 1.0))
        self.peg = np.array(sim.data.body_xpos[env.peg1_body_id])
        gripper = env.robots[0].gripper["right"]
        qpos = [sim.data.qpos[sim.model.joint_name2id(j)] for j in gripper.joints]
        self.finger_gap = abs(qpos[0] - qpos[1])
        self.success = bool(env._check_success())

    def hand_to_handle(self):
        return float(np.linalg.norm(self.eef - self.handle))

    def holding(self):
        """The fingers are closed on the handle (not on air, not fully shut)."""
        return self.hand_to_handle() < 0.03 and 0.012 < self.finger_gap < 0.06

    def nut_to_peg_xy(self):
        return float(np.linalg.norm(self.nut[:2] - self.peg[:2]))

    def nut_square_error(self):
        """How far the nut's yaw is from fitting the square peg (radians, multiples of 90 deg fit)."""
        return float(wrap(self.nut_yaw, np.pi / 2))

    def nut_axis(self):
        """The nut's z axis (its hole's axis) in world coordinates."""
        x, y, z, w = self.nut_quat
        return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])

    def grasp_yaw_error(self):
        """Yaw the hand must turn so its fingers close across the handle (mod 180 deg)."""
        return float(wrap(self.nut_yaw + np.pi / 2 - self.eef_yaw, np.pi))


def _move(delta, gain=2.0):
    return np.clip(np.asarray(delta) * gain / POS_UNIT, -1.0, 1.0)


def _turn(angle):
    return float(np.clip(2.0 * angle / ROT_UNIT, -1.0, 1.0))


def level_rotation(axis):
    """The world-frame rotation (x and y of its rotation vector) that turns ``axis`` upright."""
    up = np.array([0.0, 0.0, 1.0])
    turn = np.cross(axis, up)
    s = float(np.linalg.norm(turn))
    if s < 1e-9:
        return np.zeros(2)
    return turn[:2] / s * float(np.arctan2(s, np.dot(axis, up)))


class ScriptedExpert:
    """Solves NutAssemblySquare from ground truth. ``act(env)`` returns one action.

    Phases: approach (above the handle, fingers turned across it), descend, close (a fixed number
    of steps), lift, carry (the nut's centre above the peg, turned square to it), lower and
    release. The phase is re-derived from the state when the expert takes over
    (``reset(env)``), and a grasp that does not hold sends it back to the approach.

    While it holds the nut it tilts the wrist to keep the nut level (when the nut hangs more than
    ``LEVEL_DEADBAND`` off level), and it lowers only once the nut is within ``LEVEL_TILT`` of
    level and within ``PLACE_XY`` of the peg. Without that, a nut the robot had gripped off its
    balance point, or that swung in the fingers while carried, jams on the peg's top and the
    expert pushes down on it until the horizon: on the takeovers of two ``bench-sim`` runs that
    was how most of the supervisor's failed recoveries ended.

    The levelling has a limit: with the peg near the edge of the workspace and the handle on the
    nut's far side, a pitched wrist is past the arm's reach, and the controller holds the hand
    still short of the peg while the joints swing. So once the hand, carrying, has moved less
    than ``STALL_MOVE`` in ``STALL_STEPS`` steps, the expert holds the wrist (no more levelling
    until ``reset``) and lowers without waiting for level, as it did before it levelled.

    A nut lowered tilted can jam on the peg with its hole already around it, a few millimetres
    above the height at which the expert lets go: on the takeovers of a ``bench-sim`` run the
    expert pushed down on such nuts for 120-183 steps, some to the horizon. So once the nut,
    lowering, sits within ``AROUND_PEG`` of the peg's base and has moved less than
    ``STALL_MOVE`` in ``STALL_STEPS`` steps, the expert lets go there and the nut drops the rest of
    the way.

    Reaching for the handle (approach and descend) it turns the hand to point straight down
    when it points more than ``UPRIGHT_DEADBAND`` off. A robot, or the levelling before a nut
    slipped, can hand the hand over pitched by half a radian or more, and a pitched hand over a
    nut dropped near the peg, at the edge of the workspace, never reached the point above the
    handle: in the replays of two ``bench-sim`` runs that was how most of the lost grasps ended.
    """

    CLOSE_STEPS = 12
    UPRIGHT_DEADBAND = 0.05  # radians: a reaching hand closer to pointing down is left as it is
    LEVEL_TILT = 0.12  # radians: the nut is lowered onto the peg only this close to level
    LEVEL_DEADBAND = 0.06  # radians: closer to level than this, the wrist is left as it is
    PLACE_XY = 0.008  # metres: the nut's centre is lowered from this close above the peg
    STALL_STEPS = 8  # steps over which a carrying hand or a lowered nut that does not move stalls
    STALL_MOVE = 0.001  # metres: what "does not move" means over those steps
    RELEASE_Z = 0.03  # metres above the peg's base: a lowering nut is let go below this
    AROUND_PEG = 0.06  # metres above the peg's base: a nut this low is around the peg (top ~0.10)

    def __init__(self, speed=1.0):
        self.speed = speed
        self.phase = "approach"
        self.timer = 0
        self.stall_window = []  # the carrying hand's or lowered nut's last positions
        self.letting_go = False
        self.wrist_held = False

    def reset(self, env=None):
        """Starts over; with ``env``, from the phase its state is in (for a takeover)."""
        self._to("approach")
        self.wrist_held = False
        if env is not None and Scene(env).holding():
            self.phase = "carry"

    def _to(self, phase):
        self.phase, self.timer = phase, 0
        self.stall_window = []
        self.letting_go = False

    def _stalled(self, p):
        """Records ``p`` (the carrying hand, or the lowered nut); true once it has moved less than
        STALL_MOVE in STALL_STEPS steps of this phase."""
        self.stall_window = self.stall_window[-self.STALL_STEPS :] + [p]
        moved = np.linalg.norm(self.stall_window[-1] - self.stall_window[0])
        return len(self.stall_window) > self.STALL_STEPS and moved < self.STALL_MOVE

    def act(self, env):
        s = Scene(env)
        a = np.zeros(7)
        a[6] = -1.0
        self.timer += 1
        carrying = self.phase in ("lift", "carry", "lower") and s.holding()
        if s.success:
            a[:3] = _move([0.0, 0.0, 0.03])
            return a
        grasp_yaw = s.grasp_yaw_error()
        above = s.handle + np.array([0.0, 0.0, 0.08])
        if self.phase in ("lift", "carry", "lower") and self.timer > 3 and not s.holding():
            self._to("approach")  # the nut slipped or the grasp missed
        if self.phase == "approach":
            a[:3] = _move(above - s.eef, 2.0 * self.speed)
            a[5] = _turn(grasp_yaw)
            xy = np.linalg.norm(above[:2] - s.eef[:2])
            if xy < 0.005 and abs(grasp_yaw) < 0.06 and abs(above[2] - s.eef[2]) < 0.02:
                self._to("descend")
        elif self.phase == "descend":
            a[:3] = _move(s.handle - s.eef, 2.0 * self.speed)
            a[5] = _turn(grasp_yaw)
            if np.linalg.norm(s.handle - s.eef) < 0.006:
                self._to("close")
            elif np.linalg.norm(s.handle[:2] - s.eef[:2]) > 0.015 or self.timer > 40:
                self._to("approach")
        elif self.phase == "close":
            a[:3] = _move(s.handle - s.eef, 2.0)
            a[6] = 1.0
            if self.timer >= self.CLOSE_STEPS:
                self._to("lift" if s.holding() else "approach")
        elif self.phase == "lift":
            a[6] = 1.0
            a[:3] = _move([0.0, 0.0, CLEAR_Z - s.eef[2]], 2.0 * self.speed)
            if s.eef[2] > CLEAR_Z - 0.03:
                self._to("carry")
        else:
            a[6] = 1.0
            xy = s.peg[:2] - s.nut[:2]
            square = s.nut_square_error()
            a[5] = _turn(-square)
            if self.phase == "carry":
                a[:3] = _move([xy[0], xy[1], CLEAR_Z - s.eef[2]], 2.0 * self.speed)
                high = s.eef[2] > CLEAR_Z - 0.03
                self.wrist_held = self.wrist_held or self._stalled(s.eef)
                level = self.wrist_held or s.nut_tilt < self.LEVEL_TILT
                if np.linalg.norm(xy) < self.PLACE_XY and abs(square) < 0.05 and level and high:
                    self._to("lower")
            else:
                a[:3] = _move([xy[0], xy[1], -0.025], 2.0 * self.speed)
                low = s.nut[2] < s.peg[2] + self.RELEASE_Z
                # Jammed around the peg: let it drop the rest of the way.
                jammed = self._stalled(s.nut) and s.nut[2] < s.peg[2] + self.AROUND_PEG
                if self.letting_go or low or jammed:
                    self.letting_go = True  # until the fingers have opened (then approach)
                    a[6] = -1.0
                elif np.linalg.norm(xy) > 0.012:
                    self._to("carry")
        if carrying and not self.wrist_held and s.nut_tilt > self.LEVEL_DEADBAND:
            a[3], a[4] = (_turn(r) for r in level_rotation(s.nut_axis()))
        elif self.phase in ("approach", "descend") and s.eef_tilt > self.UPRIGHT_DEADBAND:
            # Reaching for the handle, the hand turns to point straight down: a robot (or the
            # levelling) can hand it over pitched, and a pitched hand near the edge of the
            # workspace cannot reach above the handle.
            a[3], a[4] = (_turn(r) for r in level_rotation(-s.eef_axis))
        return a
