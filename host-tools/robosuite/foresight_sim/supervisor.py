"""Supervisors: who watches the robot, when they step in, how they act and when they hand back.

A supervisor is any class with these four methods (chosen on the command line as
``--supervisor module:Class``; the module must be importable from the server's working directory
or ``PYTHONPATH``). Each may read the simulator's ground truth through ``env``, as a person
watching the robot would see the scene.

- ``reset(env)``: a new episode starts.
- ``should_intervene(env, obs, robot_action) -> bool``: called on every robot step the supervisor
  watches, before the robot's action is executed; ``True`` takes control from this step on.
- ``act(env, obs) -> action``: the supervisor's action on a step it controls (7 values in
  [-1, 1], the robot's action space).
- ``hand_back(env, obs) -> bool``: called after every step the supervisor controls; ``True``
  returns control to the robot from the next step on.

A person with a keyboard or SpaceMouse stands in by implementing the same four methods (e.g.
``should_intervene`` returns whether a key is held, ``act`` reads the device).
"""

import numpy as np

from .expert import CLEAR_Z, Scene, ScriptedExpert


class ScriptedSupervisor:
    """A scripted person: steps in by documented rules, recovers with the expert, hands back.

    It intervenes when one of these holds on a watched robot step (thresholds are attributes):

    1. grasp about to miss: the hand is at handle height within 3 cm of the handle and closing
       (the robot's grip command > 0, fingers still open) while off the handle by more than
       ``miss_xy`` (1.2 cm) or turned more than ``miss_yaw`` (0.3 rad) from across it;
    2. nut slipping or dropped: the nut was lifted off the table and is now more than 3 cm from the
       hand or tilted by more than ``tilt`` (0.35 rad), or falling;
    3. nut misaligned over the peg: the nut is within 5 cm of the peg (horizontally) and below
       ``CLEAR_Z - 0.05`` while its centre is more than ``peg_xy`` (1.2 cm) off the peg or its yaw
       more than ``peg_yaw`` (0.15 rad) from square;
    4. no progress: in the last ``stall_steps`` (60) steps neither the hand got 1 cm closer to
       the handle (nut not held) nor the nut 1 cm closer to the peg (nut held), or the hand
       wandered more than 30 cm from both handle and peg.

    Taking over, it resets the expert from the current state and acts with it; it hands control
    back once it has recovered and it has been in control for at least ``min_takeover`` (10)
    steps, or after ``max_takeover`` (150) steps. Recovered is the nut placed, or held level at
    carrying height more than ``near_peg`` (5 cm) from the peg; over the peg, only placed. A
    person who has stepped in over the peg puts the nut on it. In round 2 of a ``bench-sim`` run,
    in 12 of the 30 failed episodes the supervisor had stepped into (in every method's file), it had
    handed back the nut held level within 5 cm of the peg, and the robot then misaligned it
    again (taken over again, up to 13 times) or held it there to the horizon.
    """

    miss_xy = 0.012
    miss_yaw = 0.3
    tilt = 0.35
    peg_xy = 0.012
    peg_yaw = 0.15
    stall_steps = 60
    min_takeover = 10
    max_takeover = 150
    near_peg = 0.05  # metres: a nut this close to the peg (horizontally) is over it

    def __init__(self):
        self.expert = ScriptedExpert()
        self.reason = None

    def reset(self, env):
        self.expert.reset()
        self.history = []
        self.was_lifted = False
        self.controlled = 0
        self.reason = None

    def _progress_key(self, s):
        return s.nut_to_peg_xy() if s.holding() else s.hand_to_handle()

    def risk(self, env, robot_action):
        """The rule that fires on this state and robot action, or None."""
        s = Scene(env)
        lifted = s.nut[2] > s.peg[2] + 0.01 and s.holding()
        self.was_lifted = self.was_lifted or lifted
        self.history.append((s.holding(), self._progress_key(s)))
        near_handle = s.hand_to_handle() < 0.03 and s.eef[2] < s.handle[2] + 0.02
        closing = robot_action[6] > 0 and s.finger_gap > 0.06
        if near_handle and closing:
            off = np.linalg.norm(s.eef[:2] - s.handle[:2])
            if off > self.miss_xy or abs(s.grasp_yaw_error()) > self.miss_yaw:
                return "grasp about to miss"
        on_table = s.nut[2] < s.peg[2] - 0.01
        if self.was_lifted and not s.success:
            if (s.hand_to_handle() > 0.03 and not on_table) or s.nut_tilt > self.tilt:
                return "nut slipping or dropped"
            if on_table and s.nut_to_peg_xy() > self.near_peg:
                return "nut dropped"
        if s.holding() and s.nut_to_peg_xy() < self.near_peg and s.eef[2] < CLEAR_Z - 0.05:
            if s.nut_to_peg_xy() > self.peg_xy or abs(s.nut_square_error()) > self.peg_yaw:
                return "nut misaligned over the peg"
        if len(self.history) > self.stall_steps:
            then_held, then_key = self.history[-self.stall_steps - 1]
            now_held, now_key = self.history[-1]
            if then_held == now_held and now_key > then_key - 0.01:
                return "no progress"
        far = min(s.hand_to_handle(), float(np.linalg.norm(s.eef[:2] - s.peg[:2])))
        if far > 0.30:
            return "hand wandered off"
        return None

    def should_intervene(self, env, obs, robot_action):
        self.reason = self.risk(env, robot_action)
        if self.reason is None:
            return False
        self.expert.reset(env)
        self.controlled = 0
        return True

    def look_away(self, env):
        """An unwatched robot step: keep the bookkeeping of progress going."""
        self.risk(env, np.zeros(7))

    def act(self, env, obs):
        self.controlled += 1
        return self.expert.act(env)

    def hand_back(self, env, obs):
        s = Scene(env)
        carried = self.expert.phase == "carry" and s.holding() and s.eef[2] > CLEAR_Z - 0.04
        away = s.nut_to_peg_xy() > self.near_peg  # over the peg, the nut is put on it
        recovered = s.success or (carried and away and s.nut_tilt < self.expert.LEVEL_TILT)
        if (recovered and self.controlled >= self.min_takeover) or self.controlled >= self.max_takeover:
            self.history = []
            self.was_lifted = s.holding()
            return True
        return False
