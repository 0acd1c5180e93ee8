"""A zenoh router for the tests: `python zenoh_router.py LISTEN [CONNECT...]`; ends on SIGTERM."""

from __future__ import annotations

import json
import signal
import sys
import threading

import zenoh


def main(listen: str, connect: list[str]) -> int:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    with zenoh.open(conf):
        print("router up", flush=True)
        while not done.wait(0.2):  # timed: a signal caught on a zenoh thread is acted on here
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2:]))
