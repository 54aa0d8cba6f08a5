"""Place words on the simulated tour against the areas' true words (world.json), and what the words cost.

    .venv/bin/python benchmarks/bench_words.py [--seed 0] [--frames 600] [--size 640x480] [--min-frames 3]
    .venv/bin/python benchmarks/bench_words.py --search-places 10000     # word-search latency only

1. ``semslam simulate`` renders the tour; its world.json carries each area's true words (``AreaSpec.truth``: the
   words a person gives the area's ceiling, walls and floor, named from the textures' palettes);
2. ``semslam run-sequence`` maps it with the default settings (the daemon's Mapper: every frame's words reach its
   place);
3. each place's words come from the map API's query layer (``MapQueries.place``, the body of
   ``GET /api/v1/places/{id}``); its area is the one most of its frames show (poses.csv ``view_area``, majority).

Printed: per place (of at least ``--min-frames`` frames), its top 3 of the whole-frame colour and texture words
against its area's true words; precision@3 = hits / 3 and recall@3 = hits / true words, summed over the places
(micro average); the same for the colour and the texture words alone (top 3 of each kind); layout: per place and
region (ceiling / walls / floor rows of the image), whether the region's top colour is a true colour of the surface
that fills most of that region's pixels over the place's frames (``simulator.surface_labels``).

Cost, measured in this process on frames of the tour: ``frame_words`` (analysis image included) in ms per frame
against ``patch_signatures`` of the same frames (the default Tamura signature: the yardstick) and the mapper's
whole frame (run-sequence wall time / frames); the store's extra ms per frame for ``add_place_words`` (SQLite file;
write blocks of ``touch_place`` alone and with ``add_place_words``, alternating).

``--search-places N``: instead, the latency of word searches through the query layer (``MapQueries.list_places``,
the work behind ``GET /api/v1/places?word=``, limit 100) on a synthetic SQLite map of N places with random word
scores (Dirichlet-distributed, so each place has a few strong words) and a label on every 50th place, against the
plain list of the same map.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from api.query import MapQueries  # noqa: E402
from semslam_core.patch_grid import PatchGrid  # noqa: E402
from semslam_core.patch_signature import patch_signatures  # noqa: E402
from semslam_core.place_words import COLOURS, REGIONS, TEXTURES, _region_rows, as_dict, frame_words  # noqa: E402
from simulator import build_world, surface_labels  # noqa: E402
from storage import open_map_store  # noqa: E402

SEMSLAM = [sys.executable, "-m", "service.cli"]


def run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def top(words: list[dict], kinds: tuple[str, ...], n: int = 3) -> list[str]:
    """The first ``n`` whole-frame words of the given kinds (``word_scores`` is ranked: pinned, then score)."""
    return [w["word"] for w in words if w["region"] is None and w["kind"] in kinds and w["state"] != "hidden"][:n]


def region_truth(world, areas: list[dict], poses: list[dict], frames: list[int], height: int) -> dict[str, set]:
    """Per region: the true colours of the surface filling most of its pixels over ``frames``."""
    grid = PatchGrid()
    ph = height // grid.rows
    rows = np.repeat(_region_rows(grid), ph)  # region of every pixel row (cropped to the grid)
    surfaces = {}
    for i, a in enumerate(areas):
        surfaces[int(world.ceil_tex[i])] = set(a["truth"]["ceiling"]) & set(COLOURS)
        surfaces[int(world.wall_tex[i])] = set(a["truth"]["walls"]) & set(COLOURS)
        surfaces[int(world.floor_tex[i])] = set(a["truth"]["floor"]) & set(COLOURS)
    counts = {r: Counter() for r in REGIONS}
    for f in frames:
        p = poses[f]
        lab = surface_labels(world, float(p["x"]), float(p["y"]), float(p["heading"]), (80, height // 2))
        lab = np.repeat(lab, 2, axis=0)[: len(rows)]
        for k, region in enumerate(REGIONS):
            ids, n = np.unique(lab[rows == k], return_counts=True)
            counts[region].update(dict(zip(ids.tolist(), n.tolist(), strict=True)))
    return {r: surfaces[c.most_common(1)[0][0]] for r, c in counts.items() if c}


def costs(frames: list[np.ndarray], db: Path) -> dict[str, float]:
    grid = PatchGrid()
    words_ms, sig_ms = [], []
    for img in frames:
        t0 = time.perf_counter()
        patch_signatures(img, grid)
        t1 = time.perf_counter()
        frame_words(img, grid)
        t2 = time.perf_counter()
        sig_ms.append((t1 - t0) * 1e3)
        words_ms.append((t2 - t1) * 1e3)
    scores = [as_dict(frame_words(img, grid)) for img in frames]
    store = open_map_store(f"sqlite:///{db}")
    try:
        with store.write() as w:
            pid = w.add_place("bench", 0.0)
        base, more = [], []
        for i, s in enumerate(scores * 3):
            for with_words in ((False, True) if i % 2 == 0 else (True, False)):  # alternate the order
                t0 = time.perf_counter()
                with store.write() as w:
                    w.touch_place(pid, float(i))
                    if with_words:
                        w.add_place_words(pid, s)
                (more if with_words else base).append((time.perf_counter() - t0) * 1e3)
        rows = len(scores[0])
    finally:
        store.close()
    return {"words": float(np.median(words_ms)), "signature": float(np.median(sig_ms)),
            "store_base": float(np.median(base)), "store_words": float(np.median(more)), "rows": float(rows)}


def search_latency(n: int, db: Path) -> None:
    from api.models import PlacesQuery
    from semslam_core.place_words import VOCABULARY

    rng = np.random.default_rng(0)
    names = [w.name for w in VOCABULARY]
    store = open_map_store(f"sqlite:///{db}")
    t0 = time.perf_counter()
    with store.write() as w:
        for i in range(n):
            pid = w.add_place("r1", float(i))
            scores = np.minimum(rng.dirichlet(np.full(len(names), 0.3)) * 8, 1.0)
            w.add_place_words(pid, {k: float(v) for k, v in zip(names, scores, strict=True) if v > 0.01})
            if i % 50 == 0:
                w.set_label(pid, "red room" if i % 100 == 0 else "lab")
    print(f"synthetic map: {n} places with words in {time.perf_counter() - t0:.0f} s")
    q = MapQueries(store)
    for words in ([], ["red"], ["red", "striped walls"], ["grey floor", "bright", "coarse"]):
        ms = []
        for _ in range(30):
            t = time.perf_counter()
            res = q.list_places(PlacesQuery(word=words or None, limit=100))
            ms.append((time.perf_counter() - t) * 1e3)
        what = f"word={','.join(words)}" if words else "plain list"
        print(f"{what:36s} {res.total:>6d} places  p50 {np.median(ms):6.1f} ms  p90 {np.percentile(ms, 90):6.1f} ms")
    store.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--min-frames", type=int, default=3, help="places with fewer frames are left out")
    ap.add_argument("--cost-frames", type=int, default=60, help="frames timed for the cost figures")
    ap.add_argument("--search-places", type=int, default=0, help="only time word searches on a map of N places")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if args.search_places:
        with tempfile.TemporaryDirectory() as tmp:
            search_latency(args.search_places, Path(tmp) / "search.db")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "tour"
        run([*SEMSLAM, "simulate", "--out", str(out), "--seed", str(args.seed), "--frames", str(args.frames),
             "--size", args.size])
        db = Path(tmp) / "map.db"
        wall = run([*SEMSLAM, "run-sequence", str(out / "sequence.txt"), "--db", str(db), "--out",
                    str(Path(tmp) / "run.jsonl"), "--no-progress"])
        meta = json.loads((out / "world.json").read_text())
        areas = meta["areas"]
        with open(out / "poses.csv") as fh:
            poses = list(csv.DictReader(fh))
        lines = [json.loads(x) for x in (Path(tmp) / "run.jsonl").read_text().splitlines()]
        frames_of: dict[int, list[int]] = {}
        for ln in lines:
            frames_of.setdefault(int(ln["place_id"]), []).append(int(ln["frame"]))
        world = build_world(args.seed)
        height = int(args.size.lower().split("x")[1])
        store = open_map_store(f"sqlite:///{db}", read_only=True)
        q = MapQueries(store)
        tally = {k: [0, 0, 0] for k in ("all", "colour", "texture")}  # hits, shown, true
        layout = [0, 0]
        print(f"simulator seed {args.seed}, {args.frames} frames at {args.size}: {len(frames_of)} places "
              f"(run-sequence {wall:.0f} s); places of >= {args.min_frames} frames:")
        print(f"{'place':>5s} {'frames':>6s}  {'area':18s} {'top 3 words':44s} {'hits':>4s}  true words")
        for pid in sorted(frames_of):
            fr = frames_of[pid]
            if len(fr) < args.min_frames:
                continue
            area = Counter(int(poses[f]["view_area"]) for f in fr).most_common(1)[0][0]
            truth = areas[area]["words"]
            detail = q.place(pid).model_dump()
            for key, kinds in (("all", ("colour", "texture")), ("colour", ("colour",)), ("texture", ("texture",))):
                true = [w for w in truth if (w in COLOURS and "colour" in kinds) or (w in TEXTURES and
                                                                                      "texture" in kinds)]
                shown = top(detail["word_scores"], kinds)
                hits = len(set(shown) & set(true))
                tally[key][0] += hits
                tally[key][1] += len(shown)
                tally[key][2] += len(true)
                if key == "all":
                    print(f"{pid:>5d} {len(fr):>6d}  {areas[area]['name']:18s} {', '.join(shown):44s} {hits:>4d}  "
                          f"{', '.join(true)}")
            regional = region_truth(world, areas, poses, fr, height)
            by_region = {w["region"]: w["word"].split(" ")[0] for w in reversed(detail["word_scores"])
                         if w["kind"] == "colour" and w["region"] is not None and w["state"] != "hidden"}
            for region, colours in regional.items():
                if colours:
                    layout[1] += 1
                    layout[0] += by_region.get(region) in colours
        store.close()
        print()
        for key, (hits, shown, true) in tally.items():
            print(f"{key + ' words:':14s} precision@3 {hits / max(shown, 1):.3f}  recall@3 {hits / max(true, 1):.3f}"
                  f"  ({hits} hits of {shown} shown, {true} true)")
        print(f"{'layout:':14s} region colours right {layout[0]}/{layout[1]} ({layout[0] / max(layout[1], 1):.3f})")
        imgs = [cv2.imread(str(out / p.strip())) for p in (out / "sequence.txt").read_text().splitlines()
                [: args.cost_frames]]
        c = costs(imgs, Path(tmp) / "cost.db")
        per_frame = wall * 1e3 / len(lines)
        print(f"\ncost per frame at {args.size} (medians of {len(imgs)} frames, this process): words "
              f"{c['words']:.2f} ms = {c['words'] / c['signature']:.3f} x patch signatures ({c['signature']:.1f} ms), "
              f"{c['words'] / per_frame:.3f} x the mapper's frame (run-sequence {per_frame:.1f} ms incl. start-up);"
              f" store +{c['store_words'] - c['store_base']:.2f} ms per write block ({c['store_base']:.2f} -> "
              f"{c['store_words']:.2f} ms, {int(c['rows'])} word rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
