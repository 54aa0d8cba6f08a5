"""The simulated building: a 2D grid plan of corridors and rooms, each area with its own wall, floor and ceiling
textures.

Cells are 1 m squares; ``area_map[y, x]`` is the area id of a free cell and -1 for solid wall. A wall face takes
the wall texture of the area on the side it is seen from, so every area looks the same from inside whichever
way the robot faces, and different from every other area.

Plan (x to the right, y down; ``N`` corridor north, ``R1`` room north of it, ...)::

        R1 (x 11..17, y 1..5), door at (14, 6)
    N  corridor  x 1..28, y 7..8 ------------------------------+
    W  corridor  x 1..2,  y 9..18                  E corridor x 27..28, y 9..18 -- door (29, 13) -- R2 x 30..35
    S  corridor  x 1..28, y 19..20 ---+-------------------------+
                                      D dead-end corridor x 8..9, y 21..30

The four corridors form a loop around a solid block.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simulator import textures as tx

WALL_HEIGHT = 2.0  #: metres
CAMERA_HEIGHT = 1.0  #: metres (the horizon is the image's middle row)
MIP_LEVELS = 5
DECAL_PROBABILITY = 0.3  #: chance that a wall face (one cell wide) carries a decal
N_DECALS = 48  #: distinct decal images per world


@dataclass(frozen=True)
class AreaSpec:
    """One corridor or room: its cells (inclusive rectangles), texture families ``(name, kwargs)`` and ``truth``:
    the place words (``semslam_core.place_words`` vocabulary) a person gives each surface, named by hand from the
    texture's palette and pattern (base colours before lighting; a poster's random colours are not named)."""

    name: str
    rects: tuple[tuple[int, int, int, int], ...]  # (x0, y0, x1, y1) inclusive
    wall: tuple[str, dict]
    floor: tuple[str, dict]
    ceiling: tuple[str, dict]
    wall_repeats: int = 2  # texture repeats per wall height (1: the pattern spans the full height)
    truth: dict[str, tuple[str, ...]] = field(default_factory=dict)  # "ceiling" / "walls" / "floor" -> words

    def true_words(self) -> list[str]:
        """Every word of the area's surfaces, once, in ceiling / walls / floor order."""
        return list(dict.fromkeys(w for region in ("ceiling", "walls", "floor") for w in self.truth.get(region, ())))


AREAS: tuple[AreaSpec, ...] = (
    AreaSpec("corridor-west", ((1, 9, 2, 18),), ("planks", {"vertical": True}),
             ("noise", {"base": (0.35, 0.37, 0.42), "contrast": 0.5, "scale": 1.0}), ("acoustic", {}),
             truth={"ceiling": ("white",), "walls": ("brown", "striped"), "floor": ("grey", "fine")}),
    AreaSpec("corridor-north", ((1, 7, 28, 8),), ("bricks", {}),
             ("tiles", {"base": (0.2, 0.2, 0.22), "checker": (0.85, 0.85, 0.8), "n": 4}), ("panels", {}),
             truth={"ceiling": ("white", "plain"), "walls": ("red", "coarse"),
                    "floor": ("black", "white", "high contrast")}),
    AreaSpec("corridor-east", ((27, 9, 28, 18),), ("stripes", {"angle": "horizontal", "n": 3}),
             ("planks", {"vertical": False, "base": (0.65, 0.5, 0.32)}), ("acoustic", {"base": (0.7, 0.72, 0.75)}),
             truth={"ceiling": ("grey",), "walls": ("blue", "white", "striped", "high contrast"),
                    "floor": ("brown", "striped")}),
    AreaSpec("corridor-south", ((1, 19, 28, 20),), ("tiles", {"n": 8}),
             ("tiles", {"base": (0.55, 0.15, 0.12), "grout": (0.2, 0.2, 0.2), "n": 2}),
             ("stripes", {"angle": "vertical", "n": 2, "a": (0.6, 0.6, 0.6), "b": (0.9, 0.9, 0.9)}),
             truth={"ceiling": ("grey", "white", "striped"), "walls": ("white",), "floor": ("red",)}),
    AreaSpec("room-north", ((11, 1, 17, 5), (14, 6, 14, 6)), ("posters", {}),
             ("noise", {"base": (0.25, 0.45, 0.25), "contrast": 0.25, "scale": 3.0}), ("panels", {}), wall_repeats=1,
             truth={"ceiling": ("white", "plain"), "walls": ("white",), "floor": ("green", "low contrast")}),
    AreaSpec("room-east", ((30, 11, 35, 15), (29, 13, 29, 13)),
             ("noise", {"base": (0.6, 0.6, 0.58), "contrast": 0.6, "scale": 1.2}),
             ("stripes", {"angle": "diagonal", "n": 4, "a": (0.3, 0.3, 0.3), "b": (0.7, 0.7, 0.7)}),
             ("tiles", {"base": (0.75, 0.78, 0.85), "n": 2}),
             truth={"ceiling": ("white",), "walls": ("grey", "fine"), "floor": ("grey", "striped")}),
    AreaSpec("corridor-dead-end", ((8, 21, 9, 30),), ("doors", {}),
             ("noise", {"base": (0.5, 0.48, 0.44), "contrast": 0.2, "scale": 6.0}), ("acoustic", {}),
             wall_repeats=1,
             truth={"ceiling": ("white",), "walls": ("white", "brown"), "floor": ("grey", "low contrast")}),
)


@dataclass
class World:
    """The plan plus its textures, ready for the raycaster."""

    seed: int
    area_map: np.ndarray  # (H, W) int16: area id, -1 = solid
    names: tuple[str, ...]
    textures: np.ndarray  # (n_tex, MIP_LEVELS, T, T, 3) float32
    wall_tex: np.ndarray  # (n_areas,) texture index of each area's walls
    floor_tex: np.ndarray
    ceil_tex: np.ndarray
    wall_repeats: np.ndarray  # (n_areas,) float32
    decals: np.ndarray | None = None  # (n_decals, MIP_LEVELS, D, D, 3) float32
    decal_id: np.ndarray | None = None  # (H, W, 4) int16 per solid cell face (-x, +x, -y, +y side): decal or -1
    decal_rect: np.ndarray | None = None  # (H, W, 4, 4) float32 (u0, u1, z0, z1): face coordinate, height (m)
    wall_height: float = WALL_HEIGHT
    camera_height: float = CAMERA_HEIGHT
    meta: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.area_map.shape

    def area_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Area id at world points (-1 in solid cells or outside the plan)."""
        xi = np.floor(np.asarray(x)).astype(int)
        yi = np.floor(np.asarray(y)).astype(int)
        h, w = self.area_map.shape
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        out = np.full(np.shape(xi), -1, dtype=int)
        out[inside] = self.area_map[yi[inside], xi[inside]]
        return out


def build_world(seed: int = 0) -> World:
    """The plan above with textures drawn from ``seed`` (same seed, same world)."""
    rng = np.random.default_rng(seed)
    xs = [r[2] for a in AREAS for r in a.rects]
    ys = [r[3] for a in AREAS for r in a.rects]
    area_map = np.full((max(ys) + 2, max(xs) + 2), -1, dtype=np.int16)
    for i, a in enumerate(AREAS):
        for x0, y0, x1, y1 in a.rects:
            area_map[y0 : y1 + 1, x0 : x1 + 1] = i
    texs: list[np.ndarray] = []

    def add(spec: tuple[str, dict]) -> int:
        name, kwargs = spec
        texs.append(tx.mip_levels(tx.FAMILIES[name](rng, **kwargs), MIP_LEVELS))
        return len(texs) - 1

    wall = np.array([add(a.wall) for a in AREAS])
    floor = np.array([add(a.floor) for a in AREAS])
    ceil = np.array([add(a.ceiling) for a in AREAS])
    decals, decal_id, decal_rect = _place_decals(area_map, rng)
    return World(
        seed=seed,
        area_map=area_map,
        names=tuple(a.name for a in AREAS),
        textures=np.stack(texs),
        wall_tex=wall,
        floor_tex=floor,
        ceil_tex=ceil,
        wall_repeats=np.array([a.wall_repeats for a in AREAS], dtype=np.float32),
        decals=decals,
        decal_id=decal_id,
        decal_rect=decal_rect,
    )


def _place_decals(area_map: np.ndarray, rng: np.random.Generator):
    """Scatter decals over the wall faces that border free space (one per face at most), so that places along a
    corridor are not exact repeats of each other. Face index: 0 is the face towards -x (hit by rays going +x),
    1 towards +x, 2 towards -y, 3 towards +y."""
    h, w = area_map.shape
    decals = np.stack([tx.decal_mips(tx.decal(rng), MIP_LEVELS) for _ in range(N_DECALS)])
    decal_id = np.full((h, w, 4), -1, dtype=np.int16)
    rect = np.zeros((h, w, 4, 4), dtype=np.float32)
    solid = area_map < 0
    free = np.pad(~solid, 1, constant_values=False)
    # neighbour of each solid cell on the side each face looks at: -x, +x, -y, +y
    looks = np.stack([free[1:-1, :-2], free[1:-1, 2:], free[:-2, 1:-1], free[2:, 1:-1]], axis=-1)
    looks_free = looks & solid[..., None]
    draw = rng.random(looks_free.shape) < DECAL_PROBABILITY
    faces = looks_free & draw
    n = int(faces.sum())
    decal_id[faces] = rng.integers(0, N_DECALS, n)
    width = rng.uniform(0.25, 0.6, n)
    height = rng.uniform(0.25, 0.6, n)
    uc = rng.uniform(width / 2 + 0.05, 1 - width / 2 - 0.05)
    zc = rng.uniform(1.0, 1.6, n)
    rect[faces] = np.column_stack([uc - width / 2, uc + width / 2, zc - height / 2, zc + height / 2])
    return decals, decal_id, rect
