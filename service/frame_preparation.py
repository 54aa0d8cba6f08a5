"""A frame's work that touches no shared state, done before the mapper lock is taken (the mapper's "prepare"
stage): patch signatures (thesis 4.1.3), ORB features, gradient grid and hog (the retrieval vectors), place words,
the thumbnail, and the nearest visual words among those that exist now (``VisualVocabulary.snapshot_nearest``;
``quantize(prior=...)`` later only searches the words added since). Pure functions of the image: any number of
threads may prepare frames at once (one OpenCV ORB object per thread)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from semslam_core.patch_grid import check_frame, to_bgr_uint8
from semslam_core.patch_signature import patch_signatures
from semslam_core.pipeline import CoreConfig
from semslam_core.place_words import analysis_image, as_dict, frame_words
from semslam_core.retrieval_descriptor import FeatureConfig, FeatureExtractor, Features, grey_uint8
from semslam_core.visual_vocabulary import VisualVocabulary


@dataclass
class PreparedFrame:
    """The per-frame work that touches no shared state."""

    image: np.ndarray
    signatures: np.ndarray | None  # patch signatures (thesis 3.1.1); None: not needed (lookups)
    features: Features  # ORB keypoints
    gradient: np.ndarray | None  # gradient-grid retrieval vector
    hog: np.ndarray | None  # condition-robust regional gradient vector
    thumbnail: bytes | None
    nearest: tuple | None  # VisualVocabulary.snapshot_nearest of the ORB descriptors
    ms: float  # time spent
    words: dict[str, float] | None = None  # place words of the frame (semslam_core.place_words)
    words_ms: float = 0.0  # time spent on them (included in ms)


class FramePreparation:
    def __init__(self, core: CoreConfig, features: FeatureConfig, thumbnail_width: int) -> None:
        self.core = core
        self.features = features
        self.thumbnail_width = int(thumbnail_width)
        self._local = threading.local()  # one FeatureExtractor (OpenCV ORB object) per thread

    def prepare(self, image: np.ndarray, vocabulary: VisualVocabulary, thumbnail: bool, words: bool = False,
                signatures: bool = True) -> PreparedFrame:
        """Signatures (unless ``signatures`` is False), ORB features, gradient grid, hog, thumbnail (if asked) and
        place words (if asked) of a frame. The frame is converted to grey once for every grey consumer; the words'
        analysis image (160 px wide) is also the thumbnail's source at that width."""
        t = time.perf_counter()
        image = check_frame(image)
        ext = getattr(self._local, "extractor", None)
        if ext is None:
            ext = self._local.extractor = FeatureExtractor(self.features)
        grey = grey_uint8(image)
        sig = None
        if signatures:
            bgr = image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8
            src = grey if bgr and "hsv" not in self.core.signature.channels else image  # the same grey levels
            sig = patch_signatures(src, self.core.grid, self.core.signature)
        feats = ext.features(grey)
        grad = ext.gradient(grey)
        hog = ext.hog(grey)
        scores, small, words_ms = None, image, 0.0
        if words:
            tw = time.perf_counter()
            small = analysis_image(image, self.core.grid)
            scores = as_dict(frame_words(small, self.core.grid))
            words_ms = (time.perf_counter() - tw) * 1e3
        thumb = None
        if thumbnail:
            thumb = self.thumbnail(small if small.shape[1] == self.thumbnail_width else image)
        near = vocabulary.snapshot_nearest(feats.descriptors) if len(feats) else None
        return PreparedFrame(image, sig, feats, grad, hog, thumb, near, (time.perf_counter() - t) * 1e3, scores,
                             words_ms)

    def thumbnail(self, image: np.ndarray) -> bytes | None:
        """JPEG (quality 85) of the frame at most ``thumbnail_width`` pixels wide; None when thumbnails are off."""
        width = self.thumbnail_width
        if width <= 0:
            return None
        bgr = to_bgr_uint8(image)
        if bgr.shape[1] > width:
            bgr = cv2.resize(bgr, (width, max(1, round(bgr.shape[0] * width / bgr.shape[1]))),
                             interpolation=cv2.INTER_AREA)
        ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 85])
        return jpg.tobytes() if ok else None
