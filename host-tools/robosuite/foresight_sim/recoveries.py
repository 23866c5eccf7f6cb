"""How often the scripted expert recovers from the states the supervisor took over in.

``python -m foresight_sim.recoveries [--all] FILE.hdf5 ...`` (from ``host-tools/robosuite``, in
the bridge's environment) reads ``bench-sim`` round files, and for each episode the supervisor
stepped into and that failed (``--all``: every episode it stepped into) replays the recorded
actions up to the first takeover from the episode's seed, then lets the expert act alone to the
horizon. It prints one line per episode (file, episode, takeover step, the replayed hand's
largest distance from the recorded one, success, steps, the expert's last phase) and the count.
The replay checks itself: a distance above a millimetre means the simulator did not repeat the
recorded episode (another machine or another MuJoCo build) and the line says so.

This measures the expert's hands, not the loop: in a round the supervisor hands back once it
has recovered (``ScriptedSupervisor.hand_back``), and the robot goes on. ``--hand-back`` stops
each replay where the supervisor would hand back and says so on its line (``handed back``, the
success column then False): what is left to the robot.
"""

import argparse
import json

import h5py
import numpy as np

from .server import Session
from .supervisor import ScriptedSupervisor

MASK = (1 << 64) - 1


def episode_seed(seed, index):
    """The seed of episode ``index`` of a deployment seeded ``seed`` (``sim::episode_seed``)."""
    return seed ^ (((index + 1) * 0x9E3779B97F4A7C15) & MASK)


def takeovers(path, every):
    """(episode name, episode seed, actions, first human step, recorded hand) of the episodes."""
    with h5py.File(path, "r") as f:
        data = f["data"]
        seed = json.loads(data.attrs["env_args"])["foresight"]["seed"]
        for name in sorted(data, key=lambda k: int(k.split("_")[1])):
            ep = data[name]
            human = np.flatnonzero(ep["action_modes"][()] == 1)
            if len(human) == 0 or (ep.attrs["success"] and not every):
                continue
            t0 = int(human[0])
            hand = ep["obs/robot0_eef_pos"][t0]
            yield name, episode_seed(seed, int(name.split("_")[1])), ep["actions"][()], t0, hand


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+")
    parser.add_argument("--all", action="store_true", help="also the episodes that succeeded")
    parser.add_argument("--horizon", type=int, default=400)
    parser.add_argument("--hand-back", action="store_true", help="stop where the supervisor hands back")
    args = parser.parse_args()
    session = Session("foresight_sim.supervisor:ScriptedSupervisor", args.horizon)
    env = session.env
    recovered = handed_back = total = 0
    for path in args.files:
        for name, seed, actions, t0, hand in takeovers(path, args.all):
            session.reset({"seed": seed})
            obs = session.obs
            for a in actions[:t0]:
                obs, _, _, _ = env.step(np.clip(a, -1.0, 1.0))
            drift = float(np.abs(np.asarray(obs["robot0_eef_pos"]) - hand).max())
            supervisor = ScriptedSupervisor()
            supervisor.reset(env)
            supervisor.expert.reset(env)
            steps, success, back = t0, False, False
            while steps < args.horizon and not success and not back:
                obs, _, _, _ = env.step(np.clip(supervisor.act(env, obs), -1.0, 1.0))
                steps += 1
                success = bool(env._check_success())
                back = args.hand_back and not success and supervisor.hand_back(env, obs)
            recovered += success
            handed_back += back
            total += 1
            note = " handed back" if back else ""
            note += "" if drift < 1e-3 else "  (the replay did not repeat the recording)"
            print(f"{path} {name} {t0} {drift:.1e} {success} {steps} {supervisor.expert.phase}{note}", flush=True)
    tail = f", handed back {handed_back}" if args.hand_back else ""
    print(f"the expert recovered {recovered} of {total} takeover states{tail}")


if __name__ == "__main__":
    main()
