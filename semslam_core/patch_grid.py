"""Patch grid (thesis 3.4): a frame is cut into ``rows x cols`` equally sized patches.

The thesis cuts each 640x480 frame into 8 columns x 5 rows of 80x96-pixel patches (40 patches per frame).
Any frame size is accepted: the frame is cropped (bottom / right) to a multiple of the grid, and every patch must
be at least ``MIN_PATCH_SIDE`` pixels on each side.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MIN_PATCH_SIDE = 4


@dataclass(frozen=True)
class PatchGrid:
    """A ``rows x cols`` grid of patches (thesis 3.4: 8 cols x 5 rows of a 640x480 frame)."""

    cols: int = 8
    rows: int = 5

    def __post_init__(self) -> None:
        if int(self.cols) < 1 or int(self.rows) < 1:
            raise ValueError(f"patch grid needs at least 1x1 patches, got cols={self.cols} rows={self.rows}")

    @property
    def n_patches(self) -> int:
        return self.rows * self.cols

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)"""
        return (self.rows, self.cols)

    def patch_shape(self, frame_shape: tuple[int, ...]) -> tuple[int, int]:
        """(patch height, patch width) in pixels for a frame of ``frame_shape``; ValueError when too small."""
        if len(frame_shape) < 2:
            raise ValueError(f"frame must be 2-D (grey) or 3-D (colour), got shape {tuple(frame_shape)}")
        h, w = int(frame_shape[0]), int(frame_shape[1])
        ph, pw = h // self.rows, w // self.cols
        if ph < MIN_PATCH_SIDE or pw < MIN_PATCH_SIDE:
            raise ValueError(
                f"frame of {w}x{h} pixels with a {self.cols}x{self.rows} patch grid gives patches of {pw}x{ph} "
                f"pixels; each patch needs at least {MIN_PATCH_SIDE}x{MIN_PATCH_SIDE} pixels "
                f"(use a frame of at least {self.cols * MIN_PATCH_SIDE}x{self.rows * MIN_PATCH_SIDE} or a coarser grid)"
            )
        return ph, pw

    def crop_shape(self, frame_shape: tuple[int, ...]) -> tuple[int, int]:
        """(height, width) of the frame cropped to a multiple of the grid."""
        ph, pw = self.patch_shape(frame_shape)
        return ph * self.rows, pw * self.cols


def check_frame(frame: np.ndarray) -> np.ndarray:
    """Validate a camera frame: HxW or HxWxC (C in 1, 3, 4), dtype uint8 or uint16; ValueError otherwise."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"frame must be a numpy array, got {type(frame).__name__}")
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    if frame.ndim not in (2, 3) or (frame.ndim == 3 and frame.shape[2] not in (3, 4)):
        raise ValueError(f"frame must be HxW grey or HxWx3 BGR (HxWx4 BGRA), got shape {frame.shape}")
    if frame.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"frame must be uint8 (or uint16 grey/BGR), got dtype {frame.dtype}")
    if frame.shape[0] == 0 or frame.shape[1] == 0:
        raise ValueError(f"frame is empty: shape {frame.shape}")
    return frame


def to_grey(frame: np.ndarray) -> np.ndarray:
    """HxW float32 grey levels in 0..255 from a grey or BGR(A) uint8 frame (uint16 is scaled by 255/65535)."""
    frame = check_frame(frame)
    if frame.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        frame = cv2.cvtColor(np.ascontiguousarray(frame), code)
    if frame.dtype == np.uint16:
        return frame.astype(np.float32) * np.float32(255.0 / 65535.0)
    return frame.astype(np.float32)


def to_bgr_uint8(frame: np.ndarray) -> np.ndarray:
    """HxWx3 uint8 BGR from a grey / BGR / BGRA frame of uint8 or uint16 (for colour channels and patch memory)."""
    frame = check_frame(frame)
    if frame.dtype == np.uint16:
        frame = (frame.astype(np.float32) * np.float32(255.0 / 65535.0) + 0.5).astype(np.uint8)
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.shape[2] == 4:
        return cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_BGRA2BGR)
    return frame


def patch_view(image: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """``(rows, cols, ph, pw[, C])`` strided view of ``image`` cropped to a multiple of the grid (no copy).

    Patch ``(r, c)`` covers pixel rows ``r*ph .. (r+1)*ph-1`` and columns ``c*pw .. (c+1)*pw-1``.
    """
    ph, pw = grid.patch_shape(image.shape)
    h, w = ph * grid.rows, pw * grid.cols
    cropped = image[:h, :w]
    rest = cropped.shape[2:]
    view = cropped.reshape((grid.rows, ph, grid.cols, pw) + rest)
    return view.swapaxes(1, 2)
