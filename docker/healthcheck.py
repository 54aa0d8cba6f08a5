"""Container health check: exit 0 when the semslam daemon configured by this container's environment
(``SEMSLAM_*`` variables, optional TOML file in ``SEMSLAM_CONFIG``) answers the ``semslam/v1/stats`` Zenoh query.

Reaches the daemon the way a robot would: through the Zenoh router when the daemon is a client, else on its
listen endpoints. Usage: ``python /app/healthcheck.py [--timeout S]``.
"""

from __future__ import annotations

import argparse
import os
import sys

from service.cmd_demo import check_health
from service.config import load_settings


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the stats reply")
    args = p.parse_args(argv)
    try:
        settings = load_settings(os.environ.get("SEMSLAM_CONFIG") or None)
    except ValueError as exc:
        print(f"unhealthy: {exc}", file=sys.stderr)
        return 1
    ok, detail = check_health(settings, args.timeout)
    print(("healthy: " if ok else "unhealthy: ") + detail, file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
