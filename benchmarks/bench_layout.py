"""The viewer's layout (api/layout.py): seconds for PivotMDS + packing alone and with the collision pass, and the
smallest gap between two places against the returned spacing, on route-like graphs (a robot's path with random
loop closures) of 2k / 10k / 100k places. Both columns are measured in the same run, so their ratio holds on a
shared machine.

    .venv/bin/python benchmarks/bench_layout.py                    # 2000 10000 100000
    .venv/bin/python benchmarks/bench_layout.py --places 2000 10000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import api.layout as api_layout  # noqa: E402
from tests.api.mapgen import loop_tour as tour  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--places", type=int, nargs="+", default=[2000, 10000, 100000])
    args = ap.parse_args(argv)
    print(f"{'places':>8} {'MDS + packing s':>16} {'with collisions s':>18} {'ratio':>6} {'spacing':>9} "
          f"{'min gap':>9} {'grid?':>6}")
    for n in args.places:
        g = tour(n, loops=n // 40)
        with mock.patch.object(api_layout, "resolve_collisions", lambda xy, *a, **k: xy):
            t = time.perf_counter()
            api_layout.layout_with_spacing(g)
            mds = time.perf_counter() - t
        t = time.perf_counter()
        pos, spacing = api_layout.layout_with_spacing(g)
        full = time.perf_counter() - t
        xy = np.array(list(pos.values()))
        gaps = cKDTree(xy).query(xy, k=2)[0][:, 1]
        grid = np.isclose(gaps.min(), np.median(gaps))  # the crowded component went to the grid
        print(f"{n:>8} {mds:>16.2f} {full:>18.2f} {full / mds:>6.2f} {spacing:>9.5f} {gaps.min():>9.5f} "
              f"{'yes' if grid else 'no':>6}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
