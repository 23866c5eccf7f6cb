#!/usr/bin/env python3
"""Write the small robomimic-layout HDF5 fixtures that `tests/data_hdf5.rs` reads.

Run from the repository root (needs `pip install h5py==3.16.* numpy`):

    python3 host-tools/scripts/make_fixtures.py

It rewrites every file in `host-tools/tests/fixtures/` deterministically (fixed seed, no time
stamps: h5py's `track_times=False`). The files are committed so that `cargo test` needs no Python;
never edit them by hand, change this script and rerun it.

Layout (Sirius / robomimic conventions, SPEC.md "Labels"):

    data                      attrs: total (int), env_args (JSON string)
    data/demo_N               attrs: num_samples (int)
    data/demo_N/obs/<key>     [T x width] float
    data/demo_N/next_obs/<key>
    data/demo_N/actions       [T x 7] float
    data/demo_N/rewards       [T]
    data/demo_N/dones         [T]
    data/demo_N/states        [T x S]
    data/demo_N/action_modes  [T] int   (-1 demo, 0 robot, 1 human)
    data/demo_N/intv_labels   [T] int   (optional; -10 pre-intervention)
    mask/<filter>             [n] bytes (demo names)
"""

import json
import os

import h5py
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "tests", "fixtures")

# Observation keys and widths (a subset of robosuite's low-dim keys).
KEYS = [("robot0_eef_pos", 3), ("robot0_eef_quat", 4), ("robot0_gripper_qpos", 2), ("object", 7)]
ACTION_DIM = 7
ENV_ARGS = {"env_name": "FixtureTask", "type": 1, "env_kwargs": {"control_freq": 20}}


def intv_labels_from_modes(modes):
    """The SPEC.md rule, written independently of the Rust code so the two check each other:
    an intervention starts at a robot step followed by at least 2 human steps; the up to 15 steps
    before each start that are not human steps get -10. Other steps keep their action mode."""
    labels = np.array(modes, dtype=np.int64).copy()
    n = len(modes)
    for t in range(n - 2):
        if modes[t] == 0 and modes[t + 1] == 1 and modes[t + 2] == 1:
            # The start is the last non-human step t (the robot step the human takes over from);
            # the window is t-14 ..= t, skipping human steps.
            for s in range(max(0, t - 14), t + 1):
                if modes[s] != 1:
                    labels[s] = -10
    return labels


def three_class(labels):
    return np.array([1 if l == -10 else (2 if l == 1 else 0) for l in labels], dtype=np.int64)


def episode(rng, t, modes, obs_dtype=np.float64):
    obs = {k: rng.normal(size=(t, w)).astype(obs_dtype) for k, w in KEYS}
    next_obs = {k: np.concatenate([v[1:], v[-1:]], axis=0) for k, v in obs.items()}
    actions = rng.uniform(-1, 1, size=(t, ACTION_DIM))
    rewards = np.zeros(t)
    rewards[-1] = 1.0
    dones = np.zeros(t, dtype=np.int64)
    dones[-1] = 1
    states = rng.normal(size=(t, 5))
    return dict(obs=obs, next_obs=next_obs, actions=actions, rewards=rewards, dones=dones,
                states=states, action_modes=np.array(modes, dtype=np.int64))


def write(path, episodes, with_labels=True, masks=None, compress=False, libver=None, mutate=None,
          extras=True):
    """extras: also write the optional next_obs and states (only good.hdf5 needs them)."""
    kw = dict(track_order=False)
    if libver:
        kw["libver"] = libver
    with h5py.File(path, "w", **kw) as f:
        data = f.create_group("data")
        total = 0
        for i, ep in enumerate(episodes):
            g = data.create_group(f"demo_{i}")
            t = len(ep["action_modes"])
            g.attrs["num_samples"] = t
            total += t
            ds_kw = dict(track_times=False)
            if compress:
                ds_kw.update(compression="gzip", chunks=True)
            for k, v in ep["obs"].items():
                g.create_dataset(f"obs/{k}", data=v, **ds_kw)
            if extras:
                for k, v in ep["next_obs"].items():
                    g.create_dataset(f"next_obs/{k}", data=v, **ds_kw)
                g.create_dataset("states", data=ep["states"], **ds_kw)
            for name in ["actions", "rewards", "dones", "action_modes"]:
                g.create_dataset(name, data=ep[name], **ds_kw)
            if with_labels:
                labels = intv_labels_from_modes(list(ep["action_modes"]))
                g.create_dataset("intv_labels", data=labels, **ds_kw)
                g.create_dataset("three_class", data=three_class(labels), **ds_kw)
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(ENV_ARGS)
        if masks:
            for name, demos in masks.items():
                f.create_dataset(f"mask/{name}", data=np.array(demos, dtype="S"), track_times=False)
        if mutate:
            mutate(f)


def modes_deploy(rng, t):
    """A robot rollout with human interventions of a few steps, including one at the very start
    of the episode and one single human step (which is not an intervention start)."""
    m = [0] * t
    m[0:3] = [1, 1, 1]          # human steps at episode start: no preceding robot step
    m[10] = 1                   # single human step: not an intervention (needs >= 2)
    m[30:36] = [1] * 6          # intervention starting at robot step 29
    m[40:43] = [1] * 3          # close to the previous one: windows overlap
    return m


def main():
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(7)

    # Good: demos + a deployment episode, labels present, masks, h5py default (earliest) format.
    eps = [episode(rng, 12, [-1] * 12), episode(rng, 9, [-1] * 9), episode(rng, 50, modes_deploy(rng, 50))]
    write(os.path.join(OUT, "good.hdf5"), eps, with_labels=True,
          masks={"train": ["demo_0", "demo_2"], "valid": ["demo_1"]})
    # Values the Rust reader must reproduce, computed here independently of it.
    order = ["robot0_eef_pos", "robot0_gripper_qpos", "object", "robot0_eef_quat"]
    expected = {
        "demos": [f"demo_{i}" for i in range(len(eps))],
        "steps": [len(e["action_modes"]) for e in eps],
        "key_order": order,
        "first_obs_row_demo_2": [float(x) for x in np.concatenate([eps[2]["obs"][k][0] for k in order])],
        "last_obs_row_demo_2": [float(x) for x in np.concatenate([eps[2]["obs"][k][-1] for k in order])],
        "actions_sum": [float(e["actions"].astype(np.float32).astype(np.float64).sum()) for e in eps],
        "three_class_demo_2": [int(c) for c in three_class(intv_labels_from_modes(list(eps[2]["action_modes"])))],
    }
    with open(os.path.join(OUT, "expected.json"), "w") as f:
        json.dump(expected, f, indent=1)
        f.write("\n")

    # Good: the same data without intv_labels / three_class (Rust derives them), written with
    # gzip-chunked datasets (robomimic's --compress) and float32 observations.
    rng = np.random.default_rng(7)
    eps32 = [episode(rng, 12, [-1] * 12, np.float32), episode(rng, 9, [-1] * 9, np.float32),
             episode(rng, 50, modes_deploy(rng, 50), np.float32)]
    write(os.path.join(OUT, "good_nolabels_gzip.hdf5"), eps32, with_labels=False, compress=True,
          extras=False)

    # The same with libver="latest": HDF5 >= 2.0 writes data layout message v5, which hdf5-pure
    # 0.47 rejects; the reader must fail cleanly, naming demo and key (documented limit).
    write(os.path.join(OUT, "latest_format.hdf5"), eps32[1:2], with_labels=False, libver="latest",
          extras=False)

    # Bad files: each has exactly one defect, in demo_1.
    def bad(name, mutate):
        rng = np.random.default_rng(11)
        e = [episode(rng, 6, [-1] * 6), episode(rng, 8, [0, 0, 0, 1, 1, 0, 0, 0])]
        write(os.path.join(OUT, f"bad_{name}.hdf5"), e, mutate=mutate, extras=False)

    def missing_obs_key(f):
        del f["data/demo_1/obs/object"]

    def missing_actions(f):
        del f["data/demo_1/actions"]

    def ragged(f):
        a = f["data/demo_1/actions"][:]
        del f["data/demo_1/actions"]
        f.create_dataset("data/demo_1/actions", data=a[:-1], track_times=False)

    def wrong_dtype(f):
        a = f["data/demo_1/actions"][:]
        del f["data/demo_1/actions"]
        f.create_dataset("data/demo_1/actions", data=np.array(["x"] * len(a), dtype="S1"),
                         track_times=False)

    def nan_obs(f):
        f["data/demo_1/obs/robot0_eef_pos"][2, 1] = np.nan

    def inf_action(f):
        f["data/demo_1/actions"][3, 0] = np.inf

    def wrong_width(f):
        a = f["data/demo_1/obs/robot0_gripper_qpos"][:]
        del f["data/demo_1/obs/robot0_gripper_qpos"]
        f.create_dataset("data/demo_1/obs/robot0_gripper_qpos", data=a[:, :1], track_times=False)

    def bad_mode(f):
        f["data/demo_1/action_modes"][4] = 7

    def num_samples(f):
        f["data/demo_1"].attrs["num_samples"] = 99

    for name, m in [("missing_obs_key", missing_obs_key), ("missing_actions", missing_actions),
                    ("ragged", ragged), ("wrong_dtype", wrong_dtype), ("nan_obs", nan_obs),
                    ("inf_action", inf_action), ("wrong_width", wrong_width),
                    ("bad_mode", bad_mode), ("num_samples", num_samples)]:
        bad(name, m)


if __name__ == "__main__":
    main()
