"""Generated data for the revisit tests: a textured corridor "route" seen through a moving window, twice."""

from __future__ import annotations

import cv2
import numpy as np


def world(width: int = 2400, height: int = 160, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 255, (height, width), dtype=np.uint8), (0, 0), 2.0)
    for _ in range(width // 6):  # rectangles and discs: corners and blobs ORB can key on
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        c = int(rng.integers(0, 255))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(4, 20)), y + int(rng.integers(4, 20))), c, -1)
        else:
            cv2.circle(img, (x, y), int(rng.integers(3, 10)), c, -1)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def route(w: np.ndarray, n: int, step: int = 24, shift: int = 0, gain: float = 1.0, noise: float = 0.0,
          seed: int = 1, size: tuple[int, int] = (160, 120)) -> list[np.ndarray]:
    """``n`` frames of (width, height) ``size`` along the world, ``step`` pixels apart, offset by ``shift``."""
    rng = np.random.default_rng(seed)
    fw, fh = size
    frames = []
    for i in range(n):
        x = i * step + shift
        f = w[: fh, x : x + fw].astype(np.float32) * gain
        if noise:
            f += rng.normal(0, noise, f.shape)
        frames.append(np.clip(f, 0, 255).astype(np.uint8))
    return frames


def two_traversals(n: int = 40, seed: int = 0) -> tuple[list[np.ndarray], dict[int, set[int]]]:
    """Frames 0..n-1 (first traversal), n..2n-1 (the same route, shifted 5 px, darker, noisy); truth i -> i-n±1."""
    w = world(width=n * 24 + 200, seed=seed)
    first = route(w, n)
    second = route(w, n, shift=5, gain=0.85, noise=4.0, seed=seed + 7)
    truth = {n + i: {j for j in (i - 1, i, i + 1) if 0 <= j < n} for i in range(n)}
    return first + second, truth
