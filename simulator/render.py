"""A vectorised grid raycaster: walls by DDA over the plan for all image columns at once, floor and ceiling by
per-pixel casting, textures sampled with distance-selected mip levels.

No per-pixel Python loop: the only loop is over DDA steps (at most the plan's width + height), each step
advancing every still-flying ray together.
"""

from __future__ import annotations

import numpy as np

from simulator.textures import T
from simulator.world import World

DEFAULT_FOV_DEG = 70.0


def _cast_walls(world: World, px: float, py: float, rdx: np.ndarray, rdy: np.ndarray):
    """DDA (Amanatides & Woo) for every ray: returns perpendicular distance, side (0: x face, 1: y face),
    the hit coordinate along the face in 0..1, the area id of the last free cell the ray crossed, and the hit
    solid cell (x, y)."""
    amap = world.area_map
    h, w = amap.shape
    n = rdx.shape[0]
    with np.errstate(divide="ignore"):
        ddx = np.where(rdx == 0, 1e30, np.abs(1.0 / rdx))
        ddy = np.where(rdy == 0, 1e30, np.abs(1.0 / rdy))
    mx = np.full(n, int(np.floor(px)))
    my = np.full(n, int(np.floor(py)))
    stepx = np.where(rdx < 0, -1, 1)
    stepy = np.where(rdy < 0, -1, 1)
    sidex = np.where(rdx < 0, (px - mx) * ddx, (mx + 1.0 - px) * ddx)
    sidey = np.where(rdy < 0, (py - my) * ddy, (my + 1.0 - py) * ddy)
    start_area = int(amap[my[0], mx[0]]) if 0 <= my[0] < h and 0 <= mx[0] < w else -1
    if start_area < 0:
        raise ValueError(f"camera at ({px:.2f}, {py:.2f}) is inside a wall or outside the plan")
    last_area = np.full(n, start_area, dtype=np.int64)
    side = np.zeros(n, dtype=np.int8)
    hit = np.zeros(n, dtype=bool)
    for _ in range(h + w + 2):
        flying = ~hit
        if not flying.any():
            break
        go_x = flying & (sidex < sidey)
        go_y = flying & ~go_x
        sidex = np.where(go_x, sidex + ddx, sidex)
        mx = np.where(go_x, mx + stepx, mx)
        sidey = np.where(go_y, sidey + ddy, sidey)
        my = np.where(go_y, my + stepy, my)
        side = np.where(go_x, 0, np.where(go_y, 1, side)).astype(np.int8)
        inside = (mx >= 0) & (mx < w) & (my >= 0) & (my < h)
        cell = np.where(inside, amap[np.clip(my, 0, h - 1), np.clip(mx, 0, w - 1)], -1)
        newly = flying & (cell < 0)
        last_area = np.where(flying & ~newly, cell, last_area)
        hit |= newly
    perp = np.where(side == 0, sidex - ddx, sidey - ddy)
    perp = np.maximum(perp, 1e-4)
    along = np.where(side == 0, py + perp * rdy, px + perp * rdx)
    u = along - np.floor(along)
    u = np.where(((side == 0) & (rdx > 0)) | ((side == 1) & (rdy < 0)), 1.0 - u, u)
    return perp, side, u, last_area, mx, my


def _paint_decals(world, rgb, is_wall, z, dist, f, side, rdx, rdy, hit_x, hit_y, u_wall) -> None:
    """Overwrite the wall pixels that fall inside the decal of the face they show (in place)."""
    h, w = world.area_map.shape
    face = np.where(side == 0, np.where(rdx > 0, 0, 1), np.where(rdy > 0, 2, 3))
    cx, cy = np.clip(hit_x, 0, w - 1), np.clip(hit_y, 0, h - 1)
    did = world.decal_id[cy, cx, face].astype(np.intp)  # (W,)
    if (did < 0).all():
        return
    u0, u1, z0, z1 = world.decal_rect[cy, cx, face].T  # (W,) each
    inside = is_wall & (did >= 0)[None, :] & ((u_wall >= u0) & (u_wall < u1))[None, :] & (z >= z0) & (z < z1)
    if not inside.any():
        return
    rows, cols = np.nonzero(inside)
    d = world.decals.shape[2]
    du = ((u_wall[cols] - u0[cols]) / (u1[cols] - u0[cols]) * d).astype(np.intp).clip(0, d - 1)
    dv = ((z1[cols] - z[rows, cols]) / (z1[cols] - z0[cols]) * d).astype(np.intp).clip(0, d - 1)
    footprint = d * dist[rows, cols] / (f * (u1[cols] - u0[cols]))
    level = np.clip(np.floor(np.log2(np.maximum(footprint, 1.0))), 0, world.decals.shape[1] - 1).astype(np.intp)
    rgb[rows, cols] = world.decals[did[cols], level, dv, du]


def render(
    world: World,
    x: float,
    y: float,
    heading: float,
    size: tuple[int, int] = (640, 480),
    fov_deg: float = DEFAULT_FOV_DEG,
    noise_sigma: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """The camera image at pose ``(x, y, heading)`` (metres, radians from +x towards +y) as ``(H, W, 3)`` BGR
    uint8, ``size = (width, height)``. ``noise_sigma`` adds Gaussian sensor noise (grey levels)."""
    return render_view(world, x, y, heading, size, fov_deg, noise_sigma, rng)[0]


def _surfaces(world: World, x: float, y: float, heading: float, size: tuple[int, int], fov_deg: float) -> dict:
    """Geometry of one view: per pixel which surface (texture index) it shows, at what distance and where."""
    width, height = int(size[0]), int(size[1])
    if width < 8 or height < 8:
        raise ValueError(f"image size {width}x{height} is too small (at least 8x8)")
    f = (width / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    fx, fy = np.cos(heading), np.sin(heading)
    rx, ry = -fy, fx  # camera right (y points down the plan)
    camx = (np.arange(width) + 0.5 - width / 2.0) / f
    rdx = fx + rx * camx
    rdy = fy + ry * camx
    perp, side, u_wall, wall_area, hit_x, hit_y = _cast_walls(world, x, y, rdx, rdy)

    wh, ch = world.wall_height, world.camera_height
    horizon = height / 2.0
    yc = np.arange(height) + 0.5
    # height above the floor of the wall point each pixel would show
    z = ch + (horizon - yc)[:, None] * perp[None, :] / f
    is_wall = (z >= 0.0) & (z < wh)
    below = (yc > horizon)[:, None]
    with np.errstate(divide="ignore"):
        d_row = np.where(yc > horizon, f * ch / (yc - horizon), f * (wh - ch) / (horizon - yc))
    wx = x + d_row[:, None] * rdx[None, :]
    wy = y + d_row[:, None] * rdy[None, :]
    area = world.area_at(wx, wy)
    area = np.where(area < 0, wall_area[None, :], area)  # rounding at a wall's foot
    tex_id = np.where(below, world.floor_tex[area], world.ceil_tex[area])
    reps = world.wall_repeats[wall_area]
    tex_id = np.where(is_wall, world.wall_tex[wall_area][None, :], tex_id)
    seen = np.where(is_wall, wall_area[None, :], area)
    view = np.bincount(seen.ravel(), minlength=len(world.names)) / seen.size

    return {"f": f, "wh": wh, "ch": ch, "z": z, "is_wall": is_wall, "below": below, "wx": wx, "wy": wy,
            "d_row": d_row, "perp": perp, "side": side, "u_wall": u_wall, "rdx": rdx, "rdy": rdy, "hit_x": hit_x,
            "hit_y": hit_y, "tex_id": tex_id, "reps": reps, "view": view}


def render_view(
    world: World,
    x: float,
    y: float,
    heading: float,
    size: tuple[int, int] = (640, 480),
    fov_deg: float = DEFAULT_FOV_DEG,
    noise_sigma: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``render`` plus what the camera sees: the fraction of the image's pixels showing each area's surfaces
    (``(n_areas,)``, sums to 1)."""
    g = _surfaces(world, x, y, heading, size, fov_deg)
    f, wh, ch, z, is_wall, below = g["f"], g["wh"], g["ch"], g["z"], g["is_wall"], g["below"]
    wx, wy, d_row, perp, side, u_wall = g["wx"], g["wy"], g["d_row"], g["perp"], g["side"], g["u_wall"]
    tex_id, reps, view = g["tex_id"], g["reps"], g["view"]
    zr = z * (reps / wh)[None, :]
    u = np.where(is_wall, np.broadcast_to(u_wall[None, :], z.shape), wx - np.floor(wx))
    v = np.where(is_wall, 1.0 - (zr - np.floor(zr)), wy - np.floor(wy))
    dist = np.where(is_wall, np.broadcast_to(perp[None, :], z.shape), d_row[:, None])
    # texels per pixel: walls ~ T * d / f; floor and ceiling are seen at a grazing angle, so more in depth
    grazing = np.where(is_wall, 1.0, np.sqrt(np.maximum(dist / np.where(below, ch, wh - ch), 1.0)))
    footprint = T * dist / f * grazing
    level = np.clip(np.floor(np.log2(np.maximum(footprint, 1.0))), 0, world.textures.shape[1] - 1).astype(np.intp)
    ui = np.minimum((u * T).astype(np.intp), T - 1)
    vi = np.minimum((v * T).astype(np.intp), T - 1)
    rgb = world.textures[tex_id, level, vi, ui]  # (H, W, 3)
    if world.decals is not None:
        _paint_decals(world, rgb, is_wall, z, dist, f, side, g["rdx"], g["rdy"], g["hit_x"], g["hit_y"], u_wall)

    shade = 0.3 + 0.7 * np.exp(-dist / 9.0)
    shade = np.where(is_wall & (side[None, :] == 1), shade * 0.82, shade)
    img = rgb * shade[..., None] * 255.0
    if noise_sigma > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    return np.clip(img[..., ::-1] + 0.5, 0, 255).astype(np.uint8), view


def surface_labels(
    world: World, x: float, y: float, heading: float, size: tuple[int, int] = (640, 480),
    fov_deg: float = DEFAULT_FOV_DEG,
) -> np.ndarray:
    """Per-pixel ground truth of the view: ``(H, W)`` index of the surface each pixel shows, one label per area
    and surface (``world.wall_tex``, ``floor_tex``, ``ceil_tex``); decals count as the wall they hang on."""
    return _surfaces(world, x, y, heading, size, fov_deg)["tex_id"]
