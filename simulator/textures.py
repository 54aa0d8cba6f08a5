"""Procedural, seamlessly tiling textures for the simulated indoor world.

Every texture is a ``(T, T, 3)`` float32 RGB array in 0..1 whose pattern period divides ``T``, so it tiles
across grid cells without seams. Random parts come from periodic (FFT-filtered) noise drawn from the given
generator, so a world is deterministic per seed. Each family has a distinct texture *statistic* (coarseness,
contrast, directionality in Tamura's sense), which is what lets a texture-based place model tell areas apart.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

T = 128  #: texels per texture side (one texture repeat)


def periodic_noise(rng: np.random.Generator, size: int = T, scale: float = 8.0) -> np.ndarray:
    """Smooth, seamlessly tiling noise in 0..1: white noise low-passed in the Fourier domain (a Gaussian of
    ``size / scale`` cycles), so features are about ``scale`` texels big."""
    white = rng.standard_normal((size, size))
    f = np.fft.fftfreq(size)
    r2 = f[:, None] ** 2 + f[None, :] ** 2
    sigma = 1.0 / max(scale, 1e-3)
    smooth = np.fft.ifft2(np.fft.fft2(white) * np.exp(-r2 / (2 * sigma**2))).real
    smooth -= smooth.min()
    return (smooth / max(smooth.max(), 1e-9)).astype(np.float32)


def _colour(base: tuple[float, float, float], rng: np.random.Generator, jitter: float = 0.06) -> np.ndarray:
    return np.clip(np.asarray(base, np.float32) + rng.uniform(-jitter, jitter, 3).astype(np.float32), 0, 1)


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-texel blend of colours ``a`` and ``b`` by ``t`` (T, T) in 0..1."""
    t = t[..., None]
    return (a * (1 - t) + b * t).astype(np.float32)


def bricks(rng: np.random.Generator, base=(0.62, 0.27, 0.18), mortar=(0.78, 0.76, 0.70)) -> np.ndarray:
    """Running-bond brickwork: 4 courses per repeat, bricks half a repeat long, 3-texel mortar joints."""
    y, x = np.mgrid[0:T, 0:T]
    course_h, brick_w, joint = T // 4, T // 2, 3
    course = y // course_h
    xs = (x + (course % 2) * (brick_w // 2)) % T
    brick_id = course * 2 + xs // brick_w
    mortar_mask = ((y % course_h) < joint) | ((xs % brick_w) < joint)
    shade = rng.uniform(0.75, 1.15, brick_id.max() + 1).astype(np.float32)[brick_id]
    grain = 0.85 + 0.3 * periodic_noise(rng, scale=3.0)
    img = _colour(base, rng)[None, None, :] * (shade * grain)[..., None]
    img[mortar_mask] = _colour(mortar, rng, 0.03)
    return np.clip(img, 0, 1)


def planks(rng: np.random.Generator, base=(0.55, 0.38, 0.22), vertical: bool = True, n: int = 8) -> np.ndarray:
    """Wooden planks with a stretched grain and dark seams; vertical planks by default."""
    y, x = np.mgrid[0:T, 0:T]
    across, along = (x, y) if vertical else (y, x)
    w = T // n
    plank = across // w
    # wood grain: noise stretched 8x along the plank
    grain = periodic_noise(rng, scale=2.0)[(along // 8) % T, across % T]
    tone = rng.uniform(0.8, 1.2, n).astype(np.float32)[plank]
    stripes = 0.5 + 0.5 * np.sin(2 * np.pi * (across % w) / w * 2 + 6 * grain)
    img = _colour(base, rng)[None, None, :] * (tone * (0.75 + 0.35 * stripes))[..., None]
    img[(across % w) < 2] *= 0.35
    return np.clip(img, 0, 1)


def tiles(rng: np.random.Generator, base=(0.86, 0.88, 0.90), grout=(0.35, 0.36, 0.38), n: int = 8,
          checker: tuple[float, float, float] | None = None) -> np.ndarray:
    """Square tiles, ``n`` per repeat, with grout lines; optionally a checkerboard of two colours."""
    y, x = np.mgrid[0:T, 0:T]
    s = T // n
    tid = (y // s) * n + x // s
    c0 = _colour(base, rng, 0.03)
    jitter = rng.uniform(0.92, 1.05, n * n).astype(np.float32)[tid]
    img = np.broadcast_to(c0, (T, T, 3)).copy()
    if checker is not None:
        odd = ((y // s + x // s) % 2).astype(bool)
        img[odd] = _colour(checker, rng, 0.03)
    img *= jitter[..., None]
    img[((y % s) < 2) | ((x % s) < 2)] = _colour(grout, rng, 0.03)
    return np.clip(img, 0, 1)


def stripes(rng: np.random.Generator, a=(0.12, 0.22, 0.55), b=(0.92, 0.92, 0.85), n: int = 4,
            angle: str = "horizontal") -> np.ndarray:
    """Broad high-contrast bands (``n`` pairs per repeat): horizontal, vertical or diagonal."""
    y, x = np.mgrid[0:T, 0:T]
    coord = {"horizontal": y, "vertical": x, "diagonal": (x + y) % T}[angle]
    band = ((coord * 2 * n) // T) % 2
    soft = 0.06 * periodic_noise(rng, scale=4.0)
    return np.clip(_mix(_colour(a, rng), _colour(b, rng), band.astype(np.float32)) + soft[..., None], 0, 1)


def noise(rng: np.random.Generator, base=(0.55, 0.55, 0.53), contrast: float = 0.35, scale: float = 1.5) -> np.ndarray:
    """Fine grain (concrete, carpet): per-texel noise of the given feature size and contrast around a colour."""
    n = periodic_noise(rng, scale=scale)
    n = (n - n.mean()) / max(n.std(), 1e-6)
    return np.clip(_colour(base, rng)[None, None, :] * (1 + contrast * 0.5 * n)[..., None], 0, 1)


def posters(rng: np.random.Generator, wall=(0.90, 0.86, 0.72)) -> np.ndarray:
    """A plain wall with a large colourful poster (blobs of saturated colour in a dark frame) per repeat;
    meant for one repeat per wall height, so the poster hangs at eye level."""
    y, x = np.mgrid[0:T, 0:T]
    img = np.broadcast_to(_colour(wall, rng, 0.03), (T, T, 3)).copy()
    x0, x1, y0, y1 = int(T * 0.18), int(T * 0.82), int(T * 0.22), int(T * 0.70)
    inside = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
    frame = (x >= x0 - 3) & (x < x1 + 3) & (y >= y0 - 3) & (y < y1 + 3) & ~inside
    palette = rng.uniform(0.05, 1.0, (4, 3)).astype(np.float32)
    blobs = periodic_noise(rng, scale=14.0)
    level = np.minimum((blobs * 4).astype(int), 3)
    img[inside] = palette[level[inside]]
    img[frame] = (0.08, 0.08, 0.08)
    return np.clip(img, 0, 1)


def doors(rng: np.random.Generator, wall=(0.80, 0.82, 0.78), door=(0.36, 0.20, 0.10)) -> np.ndarray:
    """A wall with a panelled door per repeat (one repeat per wall height: the door is full height)."""
    y, x = np.mgrid[0:T, 0:T]
    img = np.broadcast_to(_colour(wall, rng, 0.03), (T, T, 3)).copy()
    x0, x1, y0 = int(T * 0.22), int(T * 0.78), int(T * 0.10)
    leaf = (x >= x0) & (x < x1) & (y >= y0)
    frame = (x >= x0 - 4) & (x < x1 + 4) & (y >= y0 - 4) & ~leaf
    dcol = _colour(door, rng)
    img[leaf] = dcol * (0.85 + 0.3 * periodic_noise(rng, scale=2.0)[leaf])[:, None]
    panel = leaf & ((((y - y0) % 36) < 3) | (((x - x0) % 36) < 3))
    img[panel] = dcol * 0.55
    img[frame] = (0.95, 0.95, 0.93)
    handle = (np.abs(x - int(T * 0.70)) < 3) & (np.abs(y - int(T * 0.58)) < 3)
    img[handle] = (0.85, 0.75, 0.30)
    return np.clip(img, 0, 1)


def plain_panels(rng: np.random.Generator, base=(0.93, 0.93, 0.92), light=(1.0, 1.0, 0.95)) -> np.ndarray:
    """Ceiling of plain panels with one bright light panel per repeat."""
    y, x = np.mgrid[0:T, 0:T]
    img = tiles(rng, base=base, grout=(0.55, 0.55, 0.55), n=2)
    lamp = (np.abs(x - T // 2) < T // 6) & (np.abs(y - T // 2) < T // 10)
    img[lamp] = light
    return img


def acoustic(rng: np.random.Generator, base=(0.82, 0.82, 0.80)) -> np.ndarray:
    """Acoustic ceiling tiles: small dark holes on a light tile grid."""
    y, x = np.mgrid[0:T, 0:T]
    img = tiles(rng, base=base, grout=(0.45, 0.45, 0.45), n=4)
    holes = ((x % 8) < 2) & ((y % 8) < 2) & (rng.random((T, T)) < 0.7)
    img[holes] *= 0.5
    return img


#: texture families by name (the names used in a world's area table)
FAMILIES: dict[str, Callable[..., np.ndarray]] = {
    "bricks": bricks,
    "planks": planks,
    "tiles": tiles,
    "stripes": stripes,
    "noise": noise,
    "posters": posters,
    "doors": doors,
    "panels": plain_panels,
    "acoustic": acoustic,
}


def mip_levels(tex: np.ndarray, levels: int) -> np.ndarray:
    """``(levels, T, T, 3)``: level k is the texture box-averaged over 2^k x 2^k texel blocks (kept at full
    size by repetition, so every level is indexed with the same texel coordinates)."""
    out = [tex]
    for k in range(1, levels):
        b = 2**k
        small = tex.reshape(T // b, b, T // b, b, 3).mean(axis=(1, 3))
        out.append(np.repeat(np.repeat(small, b, axis=0), b, axis=1))
    return np.stack(out).astype(np.float32)


D = 64  #: texels per decal side


def decal(rng: np.random.Generator) -> np.ndarray:
    """A small unique wall fixture (framed picture, sign with text bars, notice board, extinguisher box,
    clock): ``(D, D, 3)``. Decals are what makes one spot of a corridor differ from the next."""
    y, x = np.mgrid[0:D, 0:D]
    kind = int(rng.integers(5))
    if kind == 0:  # framed picture: coloured blobs in a dark or golden frame
        pal = rng.uniform(0.05, 1.0, (3, 3)).astype(np.float32)
        lvl = np.minimum((periodic_noise(rng, D, scale=6.0) * 3).astype(int), 2)
        img = pal[lvl]
        border = (x < 5) | (x >= D - 5) | (y < 5) | (y >= D - 5)
        img[border] = (0.1, 0.08, 0.05) if rng.random() < 0.5 else (0.75, 0.6, 0.2)
    elif kind == 1:  # sign: saturated background, white text bars
        img = np.broadcast_to(rng.uniform(0.0, 0.8, 3).astype(np.float32), (D, D, 3)).copy()
        for row in range(int(rng.integers(2, 5))):
            y0 = 10 + row * 13
            x1 = int(rng.integers(20, D - 8))
            img[(y >= y0) & (y < y0 + 6) & (x >= 8) & (x < x1)] = 0.97
    elif kind == 2:  # notice board: cork with pinned papers
        img = noise(rng, base=(0.62, 0.45, 0.28), contrast=0.5, scale=1.0)[:D, :D].copy()
        for _ in range(int(rng.integers(3, 7))):
            x0, y0 = rng.integers(2, D - 20, 2)
            w, h = rng.integers(10, 22, 2)
            img[(x >= x0) & (x < x0 + w) & (y >= y0) & (y < y0 + h)] = rng.uniform(0.8, 1.0, 3)
    elif kind == 3:  # extinguisher cabinet: red box, white label
        img = np.broadcast_to(np.float32([0.75, 0.08, 0.06]), (D, D, 3)).copy()
        img[(x >= 16) & (x < 48) & (y >= 36) & (y < 50)] = 0.95
        img[(x < 3) | (x >= D - 3) | (y < 3) | (y >= D - 3)] = 0.2
    else:  # clock: white face, dark rim and hands
        r = np.hypot(x - D / 2 + 0.5, y - D / 2 + 0.5)
        img = np.full((D, D, 3), 0.9, np.float32)
        img[r > D / 2 - 6] = 0.15
        a = rng.uniform(0, 2 * np.pi)
        for ang, length in ((a, 22), (a * 7.3, 15)):
            t = (x - D / 2) * np.cos(ang) + (y - D / 2) * np.sin(ang)
            n = np.abs(-(x - D / 2) * np.sin(ang) + (y - D / 2) * np.cos(ang))
            img[(n < 1.8) & (t > 0) & (t < length)] = 0.05
    return np.clip(img, 0, 1).astype(np.float32)


def decal_mips(img: np.ndarray, levels: int) -> np.ndarray:
    """``(levels, D, D, 3)`` box-filtered levels of a decal (as ``mip_levels``)."""
    out = [img]
    for k in range(1, levels):
        b = 2**k
        small = img.reshape(D // b, b, D // b, b, 3).mean(axis=(1, 3))
        out.append(np.repeat(np.repeat(small, b, axis=0), b, axis=1))
    return np.stack(out).astype(np.float32)
