#!/usr/bin/env python3
"""Start franka-sim 1.1.7 for one FR3 on 127.0.0.1 only (its command-line server binds 0.0.0.0).

    FR3_MJCF=franka/sim/fr3v2_nomesh.xml python3 franka/sim/launch.py [--port 1337]

Uses the mesh-free FR3 model next to this script unless FR3_MJCF is already set (nothing is
downloaded), enforces the FCI's communication constraints (a motion aborts after about 20 lost
command cycles, as on the real robot), runs without the gripper server, and stops cleanly on
SIGTERM or SIGINT. Prints "ready" once the server thread is up.
"""
import argparse
import logging
import os
import signal
import sys
import threading

HERE = os.path.dirname(os.path.abspath(__file__))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=1337)
    args = parser.parse_args()
    os.environ.setdefault("FR3_MJCF", os.path.join(HERE, "fr3v2_nomesh.xml"))
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")

    from franka_sim import FrankaSimServer

    server = FrankaSimServer(
        host="127.0.0.1",
        port=args.port,
        enable_vis=False,
        enable_gripper=False,
        enforce_comm_constraints=True,
    )
    stopping = threading.Event()

    def stop(signum, _frame):
        stopping.set()
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"ready: franka-sim on 127.0.0.1:{args.port}, FR3_MJCF={os.environ['FR3_MJCF']}", flush=True)
    try:
        server.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
