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


class Carrying(unittest.TestCase):
    def carry_step(self, scene):
        e = ScriptedExpert()
        e.phase = "carry"
        with mock.patch.object(expert, "Scene", lambda env: env):
            return e, e.act(scene)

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


if __name__ == "__main__":
    unittest.main()
