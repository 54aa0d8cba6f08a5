"""A generated frame sequence with known places (no files needed): three procedural layouts of two textures.

``layout_a``: stripes left, noise right; ``layout_b``: the two textures alternating patch by patch (8x5 grid);
``layout_c``: stripes on top, noise below. Stripe phase and noise change every frame, the layout does not.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

H, W = 480, 640


def _stripes(i: int, horizontal: bool = False) -> np.ndarray:
    axis = np.arange(H if horizontal else W)
    line = (((axis + i) // 6) % 2 * 255).astype(np.uint8)
    return np.tile(line[:, None], (1, W)) if horizontal else np.tile(line, (H, 1))


def _noise(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W)).astype(np.uint8)


def layout_a(i: int) -> np.ndarray:
    out = _stripes(i)
    out[:, W // 2 :] = _noise(i)[:, W // 2 :]
    return cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)


def layout_b(i: int) -> np.ndarray:
    yy, xx = np.mgrid[:H, :W]
    mask = ((yy // (H // 5) + xx // (W // 8)) % 2).astype(bool)
    return cv2.cvtColor(np.where(mask, _stripes(i), _noise(1000 + i)), cv2.COLOR_GRAY2BGR)


def layout_c(i: int) -> np.ndarray:
    out = _stripes(i, horizontal=True)
    out[H // 2 :, :] = _noise(2000 + i)[H // 2 :, :]
    return cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)


LAYOUTS = {"a": layout_a, "b": layout_b, "c": layout_c}


def frames(plan: str = "aaaabbbbcccc") -> list[np.ndarray]:
    """One frame per letter of ``plan``."""
    return [LAYOUTS[c](i) for i, c in enumerate(plan)]


def write_sequence(folder: Path, plan: str = "aaaabbbbcccc") -> Path:
    """PNG files + ``sequence.txt`` in ``folder``; returns the listing."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for i, img in enumerate(frames(plan)):
        name = f"frame_{i:04d}.png"
        cv2.imwrite(str(folder / name), img)
        names.append(name)
    listing = folder / "sequence.txt"
    listing.write_text("\n".join(names) + "\n")
    return listing
