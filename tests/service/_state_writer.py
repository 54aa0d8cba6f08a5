"""One "daemon" for tests/service/test_service_shared_state.py: a store + Mapper on a shared map, claiming its
owner as ``semslam serve`` does (then prints ``{"claimed": owner}`` and waits for a line on stdin), mapping
generated frames of one robot; prints a JSON line with its owner.

    python -m tests.service._state_writer URL DAEMON_ID|- ROBOT SEED FRAMES
"""

from __future__ import annotations

import json
import sys

from service.config import load_settings
from service.daemon import default_daemon_id
from service.map_owner import claim_owner
from service.mapper import Mapper
from storage import open_map_store_from
from tests.revisit.synth import route, world


def main(argv: list[str]) -> int:
    url, daemon_id, robot, seed, n = argv[0], argv[1], argv[2], int(argv[3]), int(argv[4])
    settings = load_settings(storage={"database_url": url, "frame_sample_every": 1},
                             daemon={"daemon_id": None if daemon_id == "-" else daemon_id})
    store = open_map_store_from(settings.storage)
    owner = claim_owner(store, settings, default_daemon_id())
    print(json.dumps({"claimed": owner}), flush=True)  # the test waits for both writers' claims, then says go:
    sys.stdin.readline()  # so both hold their owners at once and write at once, however fast either starts
    mapper = Mapper(store, settings, owner=owner)
    frames = route(world(width=n * 24 + 200, seed=seed), n)
    start = (store.robot_state(robot).last_seq or 0) + 1 if store.robot_state(robot) else 0
    for i, f in enumerate(frames):
        mapper.process_frame(robot, f, seq=start + i, stamp=float(start + i))
    mapper.close()
    store.close()
    print(json.dumps({"owner": owner, "frames": n}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
