"""Generated test images for the core tests (no files, no datasets)."""

from __future__ import annotations

import numpy as np


def stripes(h: int = 480, w: int = 640, period: int = 12, vertical: bool = True) -> np.ndarray:
    """Black/white stripes; vertical stripes vary along x."""
    axis = np.arange(w if vertical else h)
    line = ((axis // (period // 2)) % 2 * 255).astype(np.uint8)
    return np.tile(line, (h, 1)) if vertical else np.tile(line[:, None], (1, w))


def noise(h: int = 480, w: int = 640, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w)).astype(np.uint8)


def checkerboard(h: int = 480, w: int = 640, square: int = 16) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return (((yy // square + xx // square) % 2) * 255).astype(np.uint8)


def flat(h: int = 480, w: int = 640, level: int = 100) -> np.ndarray:
    return np.full((h, w), level, dtype=np.uint8)


def halves(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Left half of ``left`` next to the right half of ``right`` (same shapes)."""
    out = left.copy()
    w = left.shape[1]
    out[:, w // 2 :] = right[:, w // 2 :]
    return out
