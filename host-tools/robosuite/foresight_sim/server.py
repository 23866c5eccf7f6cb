"""The simulator side of the Foresight bridge (protocol ``foresight-sim/1``).

The Rust side (``foresight bench-sim``) starts this server as a child process and owns the loop,
the policy and the monitor; the server owns robosuite's NutAssemblySquare (Panda, OSC_POSE delta
through the BASIC composite controller, 20 Hz, low-dim observations, no renderer), the scripted
expert and the supervisor.

Transport: one JSON object per line, requests on stdin, replies on stdout (nothing else is ever
written there: library output is sent to stderr). Every reply has ``"ok"``; a failed request
gets ``{"ok": false, "error": "..."}`` and the server goes on.

Requests:

- ``{"cmd": "hello"}`` -> ``protocol``, ``env``, ``obs_keys`` (``[[name, width], ...]`` in
  concatenation order), ``action_dim``, ``horizon``, ``supervisor``.
- ``{"cmd": "reset", "seed": int, "driver": "robot" | "expert", "noise": float}`` -> ``obs``.
  ``driver = "expert"`` records a demonstration: the scripted expert acts, with Gaussian noise of
  standard deviation ``noise`` on its motion commands (the executed action).
- ``{"cmd": "step", "action": [7 floats] | null, "watch": bool}`` -> ``obs`` (after the step),
  ``executed`` (the action executed), ``mode`` (-1 demo, 0 robot, 1 human), ``took_over``
  (the supervisor stepped in on this step), ``reason`` (its rule, or null), ``handed_back``
  (control returns to the robot from the next step), ``reward``, ``success``, ``done``,
  and with the expert driving ``intended``: its command before the noise, the label a
  demonstration records (as DART does: the policy learns the expert's corrections from the
  perturbed states, not the noise).
  With the robot driving, ``action`` is the robot's proposal; the supervisor, if ``watch`` is
  true and it is not in control, decides by ``should_intervene`` whether to take over before it
  is executed; while in control it acts and decides after each step whether to hand back.
  ``done`` is true on success or at the horizon.
- ``{"cmd": "close"}`` -> ``{"ok": true}``, then the server exits.
"""

import argparse
import importlib
import json
import os
import sys

PROTOCOL = "foresight-sim/1"
OBS_KEYS = [("object-state", 14), ("robot0_eef_pos", 3), ("robot0_eef_quat", 4), ("robot0_gripper_qpos", 2)]
ACTION_DIM = 7


def protocol_channel():
    """The real stdout for replies; everything else printed to fd 1 goes to stderr."""
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return out


def load_class(spec):
    module, _, name = spec.partition(":")
    if not name:
        raise ValueError(f"--supervisor {spec!r}: expected module:Class")
    return getattr(importlib.import_module(module), name)


class Session:
    def __init__(self, supervisor_spec, horizon):
        import numpy as np
        import robosuite as suite
        from robosuite.controllers import load_composite_controller_config

        from .expert import ScriptedExpert

        self.np = np
        config = load_composite_controller_config(controller="BASIC", robot="Panda")
        self.env = suite.make(
            "NutAssemblySquare",
            robots="Panda",
            controller_configs=config,
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            control_freq=20,
            horizon=horizon + 1,
            ignore_done=True,
        )
        self.horizon = horizon
        self.supervisor_spec = supervisor_spec
        self.supervisor = load_class(supervisor_spec)()
        self.expert = ScriptedExpert()
        self.obs = None
        self.steps = 0

    def flat(self, obs):
        return [float(v) for key, _ in OBS_KEYS for v in self.np.asarray(obs[key]).ravel()]

    def hello(self, _):
        return {
            "protocol": PROTOCOL,
            "env": "NutAssemblySquare",
            "obs_keys": [list(k) for k in OBS_KEYS],
            "action_dim": ACTION_DIM,
            "horizon": self.horizon,
            "supervisor": self.supervisor_spec,
        }

    def reset(self, req):
        np = self.np
        seed = int(req["seed"])
        self.driver = req.get("driver", "robot")
        if self.driver not in ("robot", "expert"):
            raise ValueError(f"unknown driver {self.driver!r}")
        self.noise = float(req.get("noise", 0.0))
        self.rng = np.random.default_rng(seed)
        # robosuite draws the nut's placement and the arm's initial joint noise from env.rng, a
        # Generator its samplers hold a reference to: reseed it in place.
        self.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self.obs = self.env.reset()
        self.expert.reset()
        self.supervisor.reset(self.env)
        self.in_control = False
        self.steps = 0
        return {"obs": self.flat(self.obs)}

    def step(self, req):
        np = self.np
        if self.obs is None:
            raise ValueError("step before reset")
        took_over, handed_back, reason, intended = False, False, None, None
        if self.driver == "expert":
            action = self.expert.act(self.env)
            intended = [float(v) for v in np.clip(action, -1.0, 1.0)]
            action[:6] += self.rng.normal(0.0, self.noise, 6)
            mode = -1
        else:
            proposal = req.get("action")
            if proposal is None or len(proposal) != ACTION_DIM:
                raise ValueError(f"step needs an action of {ACTION_DIM} values")
            proposal = np.clip(np.asarray(proposal, dtype=float), -1.0, 1.0)
            if not np.all(np.isfinite(proposal)):
                raise ValueError("the action is not finite")
            if not self.in_control and req.get("watch", False):
                if self.supervisor.should_intervene(self.env, self.obs, proposal):
                    self.in_control, took_over = True, True
                    reason = getattr(self.supervisor, "reason", None)
            elif not self.in_control and hasattr(self.supervisor, "look_away"):
                self.supervisor.look_away(self.env)
            if self.in_control:
                action = np.asarray(self.supervisor.act(self.env, self.obs), dtype=float)
                mode = 1
            else:
                action, mode = proposal, 0
        action = np.clip(action, -1.0, 1.0)
        self.obs, reward, _, _ = self.env.step(action)
        self.steps += 1
        success = bool(self.env._check_success())
        if mode == 1 and self.supervisor.hand_back(self.env, self.obs):
            self.in_control, handed_back = False, True
        reply = {
            "obs": self.flat(self.obs),
            "executed": [float(v) for v in action],
            "mode": mode,
            "took_over": took_over,
            "reason": reason,
            "handed_back": handed_back,
            "reward": float(reward),
            "success": success,
            "done": success or self.steps >= self.horizon,
        }
        if intended is not None:
            reply["intended"] = intended
        return reply


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--supervisor", default="foresight_sim.supervisor:ScriptedSupervisor")
    parser.add_argument("--horizon", type=int, default=400)
    args = parser.parse_args()
    out = protocol_channel()
    sys.path.insert(0, os.getcwd())
    session = Session(args.supervisor, args.horizon)
    handlers = {"hello": session.hello, "reset": session.reset, "step": session.step}
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            req = json.loads(line)
            cmd = req.get("cmd")
            if cmd == "close":
                out.write(json.dumps({"ok": True}) + "\n")
                return
            if cmd not in handlers:
                raise ValueError(f"unknown command {cmd!r}")
            reply = handlers[cmd](req)
            reply["ok"] = True
        except Exception as e:  # a bad request is answered, not fatal
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        out.write(json.dumps(reply) + "\n")


if __name__ == "__main__":
    main()
