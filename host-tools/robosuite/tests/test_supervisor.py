"""When the scripted supervisor hands control back, on hand-built scenes (only numpy needed).

Run from ``host-tools/robosuite``: ``python -m unittest discover -s tests``.
"""

import os
import sys
import unittest
from unittest import mock

import numpy as np

from foresight_sim import supervisor
from foresight_sim.supervisor import ScriptedSupervisor

sys.path.insert(0, os.path.dirname(__file__))  # the expert's scenes, however the tests are run
from test_expert import held_over_peg, shifted  # noqa: E402


def hand_back(scene, controlled, phase="carry"):
    """Whether the supervisor, ``controlled`` steps into a takeover with its expert in ``phase``,
    hands back on ``scene``."""
    sup = ScriptedSupervisor()
    sup.reset(None)
    sup.expert.phase = phase
    sup.controlled = controlled
    with mock.patch.object(supervisor, "Scene", lambda env: env):
        return sup.hand_back(scene, None)


def away_from_the_peg(scene, metres):
    return shifted(scene, np.array([metres, 0.0, 0.0]))


class HandBack(unittest.TestCase):
    def test_a_level_nut_carried_away_from_the_peg_is_handed_back(self):
        self.assertTrue(hand_back(away_from_the_peg(held_over_peg(0.0), 0.12), 10))

    def test_not_before_the_least_takeover(self):
        self.assertFalse(hand_back(away_from_the_peg(held_over_peg(0.0), 0.12), 9))

    def test_a_level_nut_over_the_peg_is_kept_until_placed(self):
        self.assertFalse(hand_back(held_over_peg(0.0), 10))
        self.assertFalse(hand_back(away_from_the_peg(held_over_peg(0.0), 0.04), 100))
        placed = held_over_peg(0.0)
        placed.success = True
        self.assertTrue(hand_back(placed, 10))

    def test_a_tilted_nut_is_kept(self):
        self.assertFalse(hand_back(away_from_the_peg(held_over_peg(0.3), 0.12), 10))

    def test_every_takeover_ends_at_the_longest(self):
        self.assertTrue(hand_back(held_over_peg(0.3), ScriptedSupervisor.max_takeover))


if __name__ == "__main__":
    unittest.main()
