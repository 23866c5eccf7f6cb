"""The scripted expert's decisions on hand-built scenes (no simulator needed, only numpy).

Run from ``host-tools/robosuite``: ``python -m unittest discover -s tests``. The Rust test
``the_expert_s_own_tests_pass`` (host-tools/tests/robosuite_bridge.rs) runs them in the
bridge's virtual environment.
"""

import unittest
from unittest import mock

import numpy as np

from foresight_sim import expert
from foresight_sim.expert import CLEAR_Z, Scene, ScriptedExpert, level_rotation


def rotate(v, rotvec):
    """``v`` rotated by the rotation vector ``rotvec`` (Rodrigues)."""
    angle = np.linalg.norm(rotvec)
    if angle == 0:
        return v
    k = rotvec / angle
    return v * np.cos(angle) + np.cross(k, v) * np.sin(angle) + k * np.dot(k, v) * (1 - np.cos(angle))


def shifted(s, delta):
    """``s`` with the nut, the hand and the handle moved together by ``delta``."""
    s.nut, s.eef, s.handle = s.nut + delta, s.eef + delta, s.handle + delta
    return s


def held_over_peg(tilt, about=(0.0, 1.0, 0.0)):
    """A scene: the nut held at carrying height, centred above the peg, square to it, its axis
    ``tilt`` radians off vertical about the world axis ``about``."""
    s = Scene.__new__(Scene)
    s.peg = np.array([0.23, 0.10, 0.85])
    s.nut = np.array([0.23, 0.10, CLEAR_Z - 0.005])
    s.eef = s.nut + np.array([0.054, 0.0, 0.005])
    s.handle = s.eef.copy()
    about = np.asarray(about, dtype=float) / np.linalg.norm(about)
    s.nut_quat = np.array([*np.sin(0.5 * tilt) * about, np.cos(0.5 * tilt)])
    s.nut_yaw = 0.0
    s.nut_tilt = abs(tilt)
    s.eef_yaw = np.pi / 2
    s.eef_tilt = 0.0
    s.finger_gap = 0.03
    s.success = False
    return s


class LevelRotation(unittest.TestCase):
    def test_it_turns_a_tilted_axis_upright(self):
        rng = np.random.default_rng(0)
        for _ in range(100):
            axis = rng.normal(size=3)
            axis[2] = abs(axis[2]) + 0.1
            axis /= np.linalg.norm(axis)
            r = level_rotation(axis)
            self.assertTrue(np.allclose(rotate(axis, np.array([r[0], r[1], 0.0])), [0, 0, 1], atol=1e-9))

    def test_an_upright_axis_needs_no_turn(self):
        self.assertTrue(np.array_equal(level_rotation(np.array([0.0, 0.0, 1.0])), np.zeros(2)))


def carry(scenes):
    """The expert's actions on ``scenes`` in turn, from the carry phase."""
    e = ScriptedExpert()
    e.phase = "carry"
    with mock.patch.object(expert, "Scene", lambda env: env):
        return e, [e.act(s) for s in scenes]


class Carrying(unittest.TestCase):
    def carry_step(self, scene):
        e, (a,) = carry([scene])
        return e, a

    def test_a_tilted_nut_is_levelled_above_the_peg_not_lowered(self):
        for about in [(0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.6, -0.8, 0.0)]:
            scene = held_over_peg(0.3, about)
            e, a = self.carry_step(scene)
            self.assertEqual(e.phase, "carry", about)
            self.assertEqual(a[6], 1.0)
            # The commanded wrist turn (a unit action is ROT_UNIT radians) brings the axis closer
            # to vertical.
            turn = np.array([a[3], a[4], 0.0]) * expert.ROT_UNIT
            self.assertGreater(np.linalg.norm(turn), 0.0)
            after = rotate(scene.nut_axis(), turn * 0.5)
            self.assertGreater(after[2], scene.nut_axis()[2], about)

    def test_a_level_nut_above_the_peg_is_lowered_and_the_wrist_left_alone(self):
        e, a = self.carry_step(held_over_peg(0.02))
        self.assertEqual(e.phase, "lower")
        self.assertEqual((a[3], a[4]), (0.0, 0.0))

    def test_a_nut_off_the_peg_by_more_than_the_placing_tolerance_is_not_lowered(self):
        scene = held_over_peg(0.0)
        scene.nut = scene.nut + np.array([ScriptedExpert.PLACE_XY * 1.5, 0.0, 0.0])
        e, _ = self.carry_step(scene)
        self.assertEqual(e.phase, "carry")


class Stalled(unittest.TestCase):
    """At the edge of its reach the hand stops short of the peg while the wrist pitches."""

    def short_of_the_peg(self, hand_step=0.0, steps=ScriptedExpert.STALL_STEPS + 1):
        """A tilted nut held 14 mm short of the peg, the hand moving ``hand_step`` a step."""
        scenes = []
        for i in range(steps):
            scenes.append(shifted(held_over_peg(0.3), np.array([-0.014 + i * hand_step, 0.0, 0.0])))
        return scenes

    def test_a_hand_that_stops_short_has_its_wrist_held_and_then_lowers_a_tilted_nut(self):
        scenes = self.short_of_the_peg()
        e, actions = carry(scenes)
        # Levelling until the hand has been still for STALL_STEPS steps, then the wrist is held.
        self.assertTrue(all(np.abs(a[3:5]).sum() > 0 for a in actions[:-1]))
        self.assertEqual(tuple(actions[-1][3:5]), (0.0, 0.0))
        self.assertTrue(e.wrist_held)
        # Once over the peg it lowers the nut as it hangs, and does not level it any more.
        with mock.patch.object(expert, "Scene", lambda env: env):
            a = e.act(held_over_peg(0.3))
            self.assertEqual(e.phase, "lower")
            self.assertEqual(tuple(a[3:5]), (0.0, 0.0))
            a = e.act(held_over_peg(0.3))
            self.assertEqual(tuple(a[3:5]), (0.0, 0.0))

    def test_a_hand_still_moving_keeps_levelling(self):
        # 0.2 mm a step is 1.6 mm over the stall window: slow, but not stalled.
        e, actions = carry(self.short_of_the_peg(hand_step=0.0002, steps=30))
        self.assertFalse(e.wrist_held)
        self.assertTrue(all(np.abs(a[3:5]).sum() > 0 for a in actions))

    def test_a_takeover_starts_with_the_wrist_free(self):
        e, _ = carry(self.short_of_the_peg())
        e.reset()
        self.assertFalse(e.wrist_held)


def lowered(heights, tilt=0.4):
    """Scenes of a tilted nut held over the peg, its centre at each of ``heights`` above the
    peg's base in turn (the hand above it as it holds it)."""
    scenes = []
    for h in heights:
        s = held_over_peg(tilt)
        scenes.append(shifted(s, np.array([0.0, 0.0, s.peg[2] + h - s.nut[2]])))
    return scenes


def lower(scenes):
    """The expert and its grip commands on ``scenes`` in turn, from the lower phase."""
    e = ScriptedExpert()
    e.phase = "lower"
    with mock.patch.object(expert, "Scene", lambda env: env):
        return e, [e.act(s)[6] for s in scenes]


class Jammed(unittest.TestCase):
    """A tilted nut lowered onto the peg can stick with its hole around the peg."""

    steps = ScriptedExpert.STALL_STEPS + 1

    def test_a_nut_stuck_around_the_peg_is_let_go(self):
        e, grips = lower(lowered([0.036] * self.steps))
        self.assertTrue(all(g == 1.0 for g in grips[:-1]), grips)
        self.assertEqual(grips[-1], -1.0)
        # Letting go holds while the fingers open, even as the freed nut moves.
        with mock.patch.object(expert, "Scene", lambda env: env):
            (moved,) = lowered([0.045])
            moved.nut = moved.nut + np.array([0.02, 0.0, 0.0])
            self.assertEqual(e.act(moved)[6], -1.0)

    def test_a_nut_still_sliding_down_is_held(self):
        heights = [0.058 - 0.002 * i for i in range(self.steps)]
        self.assertTrue(all(g == 1.0 for g in lower(lowered(heights))[1]))

    def test_a_nut_stuck_higher_up_or_on_the_peg_s_top_is_held(self):
        # Just above the band around the peg, and resting on the top (about 10 cm up).
        for h in (ScriptedExpert.AROUND_PEG + 0.005, 0.105):
            self.assertTrue(all(g == 1.0 for g in lower(lowered([h] * self.steps))[1]), h)

    def test_letting_go_ends_with_the_phase(self):
        e, grips = lower(lowered([0.036] * self.steps))
        self.assertEqual(grips[-1], -1.0)
        # The fingers open (the nut is no longer held): back to the approach, the latch cleared.
        (opened,) = lowered([0.02])
        opened.finger_gap = 0.08
        with mock.patch.object(expert, "Scene", lambda env: env):
            for _ in range(4):
                e.act(opened)
        self.assertEqual(e.phase, "approach")
        self.assertFalse(e.letting_go)

    def test_a_nut_down_the_peg_is_let_go_at_once(self):
        _, (grip,) = lower(lowered([ScriptedExpert.RELEASE_Z - 0.005]))
        self.assertEqual(grip, -1.0)


def reaching(tilt, about=(0.0, 1.0, 0.0)):
    """A scene: the nut on the table, the open hand 10 cm beside and above its handle, the
    fingers pointing ``tilt`` radians off straight down, turned about the world axis ``about``."""
    s = Scene.__new__(Scene)
    s.peg = np.array([0.23, 0.10, 0.85])
    s.nut = np.array([0.10, 0.10, 0.83])
    s.handle = s.nut + np.array([0.054, 0.0, 0.0])
    s.eef = s.handle + np.array([-0.10, 0.0, 0.12])
    about = np.asarray(about, dtype=float) / np.linalg.norm(about)
    s.eef_axis = rotate(np.array([0.0, 0.0, -1.0]), about * tilt)
    s.eef_tilt = abs(tilt)
    s.nut_quat = np.array([0.0, 0.0, 0.0, 1.0])
    s.nut_yaw = 0.0
    s.nut_tilt = 0.0
    s.eef_yaw = np.pi / 2
    s.finger_gap = 0.08
    s.success = False
    return s


class Reaching(unittest.TestCase):
    def act(self, scene, phase="approach"):
        e = ScriptedExpert()
        e.phase = phase
        with mock.patch.object(expert, "Scene", lambda env: env):
            return e.act(scene)

    def test_a_pitched_hand_turns_to_point_down_as_it_reaches(self):
        for phase in ("approach", "descend"):
            for about in [(0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.6, -0.8, 0.0)]:
                scene = reaching(0.5, about)
                a = self.act(scene, phase)
                turn = np.array([a[3], a[4], 0.0]) * expert.ROT_UNIT
                self.assertGreater(np.linalg.norm(turn), 0.0, (phase, about))
                # Half the commanded turn already brings the fingers closer to straight down.
                after = rotate(scene.eef_axis, turn * 0.5)
                self.assertLess(after[2], scene.eef_axis[2], (phase, about))
                self.assertEqual(a[6], -1.0)

    def test_a_hand_pointing_down_is_left_as_it_is(self):
        a = self.act(reaching(ScriptedExpert.UPRIGHT_DEADBAND / 2))
        self.assertEqual((a[3], a[4]), (0.0, 0.0))
        self.assertGreater(np.abs(a[:3]).sum(), 0.0)

    def test_the_fingers_closing_on_the_handle_do_not_turn(self):
        a = self.act(reaching(0.5), "close")
        self.assertEqual((a[3], a[4]), (0.0, 0.0))


if __name__ == "__main__":
    unittest.main()
