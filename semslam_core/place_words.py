"""Place words (thesis 1.3 and 3.3: a robot told to "go to the red room" must understand "red"): every frame
is described in a fixed vocabulary of words, each with a score in [0, 1], and a place's words are the means
over its frames, kept up to date as the place gains frames.

A frame is analysed at ``ANALYSIS_WIDTH`` pixels wide (``cv2.INTER_AREA``, never enlarged), so a word means the
same at any camera resolution, and on the core's patch grid (thesis 3.4). Regions are the quadrant rows of that
grid (Fig. 4.7, ``clusters.quadrant_of``): row 1 ``ceiling``, row 2 ``walls``, row 3 ``floor`` (a 5-row grid
splits 2 / 1 / 2). Every word exists for the whole frame (``red``) and per region (``red walls``), except the
brightness words (whole frame only).

**Colour** (the 11 basic colour terms of Berlin & Kay, 1969): each pixel of the analysis image is named from its
HSV (OpenCV, 8-bit: hue ``H`` in degrees = 2 x OpenCV's 0..179, saturation ``S`` and value ``V`` as fractions of
255, the calibration of ``patch_signature.hsv_means``), first rule that applies:

====================  =========================================================================
``black``             ``V < BLACK_V`` (0.20)
``white`` / ``grey``  ``S < GREY_S`` (0.20): ``white`` when ``V >= WHITE_V`` (0.75), else ``grey``
``pink``              red hue (below) with ``S < PINK_S`` (0.50) and ``V >= PINK_V`` (0.70)
``brown``             orange or yellow hue with ``V < BROWN_V`` (0.60)
hue names             ``red`` [345, 15), ``orange`` [15, 40), ``yellow`` [40, 70), ``green`` [70, 170),
                      ``blue`` [170, 260), ``purple`` [260, 290), ``pink`` [290, 345) degrees
====================  =========================================================================

A colour word's frame score is the fraction of the pixels (of the frame, or of the region) with that name.

**Texture** from Tamura's features (thesis 4.1.3, ``patch_signature.tamura_raw``: raw coarseness ``F_crs`` in
[2, 32], contrast ``F_con`` in [0, 127.5], Tamura directionality ``F_dir`` in [0, 1], over the whole analysis
frame) per patch of the grid; a texture word's frame score is the fraction of the patches (of the frame or the
region) that carry it:

* contrast (every patch at most one): ``plain`` ``F_con < PLAIN_CONTRAST`` (5; a flat surface with sensor
  noise), ``low contrast`` below ``LOW_CONTRAST`` (15), ``high contrast`` from ``HIGH_CONTRAST`` (40). Tamura's
  contrast of a two-level pattern is half its amplitude in grey levels, of Gaussian noise 0.76 sigma.
* coarseness (textured patches only, ``F_con >= TEXTURE_CONTRAST`` (10): a visible texture, Tamura's coarseness
  of a nearly flat patch follows its shading): ``fine`` ``F_crs <= FINE_COARSENESS`` (4),
  ``coarse`` ``F_crs >= COARSE_COARSENESS`` (12): the lower and upper thirds of Tamura's window range [2, 32] on a
  log scale (pixel noise and checkerboards of up to 4 analysis pixels are fine, noise blurred by sigma 4 coarse).
* directionality (textured patches, as above, with edge pixels): ``striped`` ``F_dir >= STRIPED_DIRECTIONALITY`` (0.95:
  one orientation, bands), ``oriented`` from ``ORIENTED_DIRECTIONALITY`` (0.78: a dominant orientation, e.g.
  grain), ``isotropic`` below it (noise about 0.67, two orthogonal orientations 0.5).

**Brightness**: the frame's mean grey level ``Y`` (``cv2.COLOR_BGR2GRAY``, fraction of 255): ``bright`` scores
``(Y - 0.45) / 0.15`` and ``dark`` ``(0.35 - Y) / 0.15``, clipped to [0, 1] (full at ``Y >= 0.60`` /
``Y <= 0.20``).

**Places** (``PlaceWords``): a word's place score is the mean of its frame scores over the place's frames; the
running sums are all that is kept (one addition per frame, never a re-read of the place's frames). A place
*has* a word when its score reaches ``LISTED_SCORE`` (0.20). Its layout phrase (``describe``) names each region's
dominant colour when that scores at least ``DOMINANT_SCORE`` (0.35): "red above, grey floor" (ceiling and walls
alike), "white ceiling, blue walls, brown floor", plus the strongest regional texture word of
``PHRASE_TEXTURES`` from ``DOMINANT_SCORE`` ("; striped walls").
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from .clusters import quadrant_of
from .patch_grid import MIN_PATCH_SIDE, PatchGrid, check_frame, to_bgr_uint8
from .patch_signature import grey_u8, tamura_raw

ANALYSIS_WIDTH = 160  #: pixels; frames are analysed at this width (never enlarged)

COLOURS = ("black", "grey", "white", "red", "orange", "yellow", "green", "blue", "purple", "pink", "brown")
TEXTURES = ("plain", "low contrast", "high contrast", "fine", "coarse", "striped", "oriented", "isotropic")
BRIGHTNESS = ("bright", "dark")
REGIONS = ("ceiling", "walls", "floor")  #: quadrant rows 1, 2, 3 (Fig. 4.7)

BLACK_V, GREY_S, WHITE_V = 0.20, 0.20, 0.75
PINK_S, PINK_V, BROWN_V = 0.50, 0.70, 0.60
#: hue bands in degrees [start, end): (name, start, end); red wraps round 0
HUE_BANDS = (("red", 345.0, 15.0), ("orange", 15.0, 40.0), ("yellow", 40.0, 70.0), ("green", 70.0, 170.0),
             ("blue", 170.0, 260.0), ("purple", 260.0, 290.0), ("pink", 290.0, 345.0))

PLAIN_CONTRAST, LOW_CONTRAST, HIGH_CONTRAST = 5.0, 15.0, 40.0
TEXTURE_CONTRAST = 10.0  #: coarseness and directionality words from this contrast
FINE_COARSENESS, COARSE_COARSENESS = 4.0, 12.0
STRIPED_DIRECTIONALITY, ORIENTED_DIRECTIONALITY = 0.95, 0.78
BRIGHT_FROM, DARK_FROM, BRIGHTNESS_RAMP = 0.45, 0.35, 0.15

#: texture words a layout phrase may name (the others say what a surface lacks)
PHRASE_TEXTURES = ("striped", "oriented", "coarse", "fine", "high contrast", "plain")
LISTED_SCORE = 0.20  #: a place has a word when its score reaches this
DOMINANT_SCORE = 0.35  #: a region's colour / texture enters the layout phrase from this score

#: accepted spellings of words (query input), mapped onto the vocabulary's
ALIASES = {"gray": "grey", "wall": "walls", "ceilings": "ceiling", "floors": "floor", "violet": "purple",
           "high-contrast": "high contrast", "low-contrast": "low contrast", "stripy": "striped",
           "stripes": "striped", "light": "bright"}


@dataclass(frozen=True)
class Word:
    """One word of the vocabulary: ``name`` as stored and queried ("red", "grey floor"), its ``kind``
    (colour / texture / brightness), ``region`` (None: the whole frame) and ``base`` (the name without the
    region)."""

    name: str
    kind: str
    region: str | None
    base: str


def _vocabulary() -> tuple[Word, ...]:
    words = [Word(c, "colour", None, c) for c in COLOURS]
    words += [Word(t, "texture", None, t) for t in TEXTURES]
    words += [Word(b, "brightness", None, b) for b in BRIGHTNESS]
    for region in REGIONS:
        words += [Word(f"{c} {region}", "colour", region, c) for c in COLOURS]
        words += [Word(f"{t} {region}", "texture", region, t) for t in TEXTURES]
    return tuple(words)


VOCABULARY: tuple[Word, ...] = _vocabulary()
WORDS: dict[str, Word] = {w.name: w for w in VOCABULARY}
INDEX: dict[str, int] = {w.name: i for i, w in enumerate(VOCABULARY)}
_N_COL, _N_TEX = len(COLOURS), len(TEXTURES)
_REGION_BASE = {r: INDEX[f"{COLOURS[0]} {r}"] for r in REGIONS}  # first index of each region's block


def normalise_word(text: str) -> str:
    """A vocabulary word from query input: case, spacing and the ``ALIASES`` forgiven ("Gray  Wall" -> "grey
    walls"; ``_``, ``+`` and ``%20`` count as spaces, for selectors that cannot hold one); ``ValueError`` naming
    the closest words otherwise."""
    tokens = re.sub(r"(?:%20|[\s_+])+", " ", str(text).strip().lower()).split(" ")
    name = " ".join(ALIASES.get(t, t) for t in tokens if t)
    name = ALIASES.get(name, name)
    if name in WORDS:
        return name
    close = difflib.get_close_matches(name, list(WORDS), n=3, cutoff=0.6)
    hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
    raise ValueError(f"unknown word {str(text)[:60]!r}{hint}; words are a colour ({', '.join(COLOURS)}), a texture "
                     f"({', '.join(TEXTURES)}) or {' / '.join(BRIGHTNESS)}, optionally followed by a region "
                     f"({', '.join(REGIONS)}), e.g. 'red', 'grey floor', 'striped walls'")


# ------------------------------------------------------------------------------------------- per frame
def name_colours(h_deg: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Index into ``COLOURS`` of each (hue in degrees, saturation, value in [0, 1]): the rules of the module
    docstring, first rule that applies. The reference form; ``colour_names`` applies it through a table."""
    h_deg, s, v = (np.asarray(a, dtype=np.float64) for a in (h_deg, s, v))
    idx = {c: i for i, c in enumerate(COLOURS)}
    out = np.full(np.broadcast(h_deg, s, v).shape, idx["red"], dtype=np.uint8)
    h = np.broadcast_to(h_deg, out.shape)
    for name, start, end in HUE_BANDS:
        if name != "red":
            out[(h >= start) & (h < end)] = idx[name]
    sb, vb = np.broadcast_to(s, out.shape), np.broadcast_to(v, out.shape)
    red = out == idx["red"]
    out[red & (sb < PINK_S) & (vb >= PINK_V)] = idx["pink"]
    out[((out == idx["orange"]) | (out == idx["yellow"])) & (vb < BROWN_V)] = idx["brown"]
    grey = sb < GREY_S
    out[grey] = np.where(vb[grey] >= WHITE_V, idx["white"], idx["grey"])
    out[vb < BLACK_V] = idx["black"]
    return out


def _classes(thresholds: tuple[float, ...]) -> np.ndarray:
    """(256,) uint8: for each 8-bit level, how many of ``thresholds`` its fraction of 255 reaches."""
    frac = np.arange(256, dtype=np.float64) / 255.0
    return sum((frac >= t).astype(np.uint8) for t in sorted(thresholds)).astype(np.uint8)


_S_THRESHOLDS = (GREY_S, PINK_S)
_V_THRESHOLDS = (BLACK_V, BROWN_V, PINK_V, WHITE_V)
_S_CLASS, _V_CLASS = _classes(_S_THRESHOLDS), _classes(_V_THRESHOLDS)
_NV = len(_V_THRESHOLDS) + 1
_NSV = (len(_S_THRESHOLDS) + 1) * _NV


def _colour_table() -> np.ndarray:
    """(180 * _NSV,) uint8 colour of every (OpenCV hue, saturation class, value class): the rules are threshold
    comparisons, so one representative level per class decides the whole class."""
    s_rep = np.array([np.flatnonzero(c == _S_CLASS)[0] for c in range(len(_S_THRESHOLDS) + 1)]) / 255.0
    v_rep = np.array([np.flatnonzero(c == _V_CLASS)[0] for c in range(_NV)]) / 255.0
    h = np.arange(180, dtype=np.float64)[:, None, None] * 2.0
    return np.ascontiguousarray(name_colours(h, s_rep[None, :, None], v_rep[None, None, :]).reshape(-1))


_COLOUR_TABLE = _colour_table()


def colour_names(bgr: np.ndarray) -> np.ndarray:
    """(H, W) uint8 index into ``COLOURS`` of every pixel of an 8-bit BGR image: ``name_colours`` of its HSV,
    looked up in a table over (hue, saturation class, value class) (``cv2.LUT`` for the classes)."""
    hsv = cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2HSV)
    h, s, v = cv2.split(hsv)
    key = h.astype(np.uint16) * _NSV
    key += cv2.LUT(s, _S_CLASS).astype(np.uint16) * _NV
    key += cv2.LUT(v, _V_CLASS)
    return _COLOUR_TABLE[key]


def analysis_image(frame: np.ndarray, grid: PatchGrid) -> np.ndarray:
    """The frame as 8-bit BGR at ``ANALYSIS_WIDTH`` pixels wide (box averages: ``INTER_AREA`` halvings while at
    least twice as wide, then one ``INTER_AREA`` step; OpenCV's direct 4:1 ``INTER_AREA`` is 4x slower). A
    narrower frame is used as it is, and never so small that a patch of ``grid`` drops below
    ``MIN_PATCH_SIDE``."""
    bgr = to_bgr_uint8(check_frame(frame))
    h, w = bgr.shape[:2]
    if w <= ANALYSIS_WIDTH:
        return bgr
    nw, nh = ANALYSIS_WIDTH, max(1, round(h * ANALYSIS_WIDTH / w))
    if nh // grid.rows < MIN_PATCH_SIDE or nw // grid.cols < MIN_PATCH_SIDE:
        return bgr
    out = bgr
    while out.shape[1] >= 2 * nw and out.shape[0] >= 2 * nh:
        out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2), interpolation=cv2.INTER_AREA)
    if out.shape[:2] != (nh, nw):
        out = cv2.resize(out, (nw, nh), interpolation=cv2.INTER_AREA)
    return out


def _region_rows(grid: PatchGrid) -> np.ndarray:
    """(rows,) region index 0..2 of every patch row (its quadrant row, Fig. 4.7)."""
    return np.array([quadrant_of(0.0, r, grid.rows, grid.cols)[1] - 1 for r in range(grid.rows)], dtype=np.intp)


def texture_flags(raw: np.ndarray) -> np.ndarray:
    """(n_patches, len(TEXTURES)) bool: which texture words each patch carries, from raw Tamura
    ``[F_crs, F_con, F_dir]`` rows (thresholds of the module docstring)."""
    crs, con, fdir = raw[:, 0], raw[:, 1], raw[:, 2]
    textured = con >= TEXTURE_CONTRAST
    edged = textured & (fdir > 0.0)
    flags = {
        "plain": con < PLAIN_CONTRAST,
        "low contrast": (con >= PLAIN_CONTRAST) & (con < LOW_CONTRAST),
        "high contrast": con >= HIGH_CONTRAST,
        "fine": textured & (crs <= FINE_COARSENESS),
        "coarse": textured & (crs >= COARSE_COARSENESS),
        "striped": edged & (fdir >= STRIPED_DIRECTIONALITY),
        "oriented": edged & (fdir >= ORIENTED_DIRECTIONALITY) & (fdir < STRIPED_DIRECTIONALITY),
        "isotropic": edged & (fdir < ORIENTED_DIRECTIONALITY),
    }
    return np.stack([flags[t] for t in TEXTURES], axis=1)


def frame_words(frame: np.ndarray, grid: PatchGrid | None = None) -> np.ndarray:
    """(len(VOCABULARY),) float32 frame scores of every word (module docstring), in ``VOCABULARY`` order.

    Pure function of the frame: one resize, one HSV conversion, one Tamura pass over the analysis image and
    per-patch counts (``np.bincount`` over ``patch * 16 + colour`` keys); about 2 ms for any frame size."""
    grid = grid or PatchGrid()
    img = analysis_image(frame, grid)
    ph, pw = grid.patch_shape(img.shape)
    img = img[: ph * grid.rows, : pw * grid.cols]
    n_p = grid.n_patches
    names = colour_names(img)
    pidx = (np.arange(grid.rows).repeat(ph)[:, None] * grid.cols + np.arange(grid.cols).repeat(pw)[None, :])
    counts = np.bincount((pidx * 16 + names).ravel(), minlength=n_p * 16).reshape(n_p, 16)[:, :_N_COL]
    grey = grey_u8(img)
    flags = texture_flags(tamura_raw(grey, grid)).astype(np.float64)
    region = np.repeat(_region_rows(grid), grid.cols)  # region of every patch, row-major
    out = np.zeros(len(VOCABULARY), dtype=np.float32)
    out[:_N_COL] = counts.sum(axis=0) / counts.sum()
    out[_N_COL : _N_COL + _N_TEX] = flags.mean(axis=0)
    y = float(grey.mean()) / 255.0
    out[INDEX["bright"]] = np.clip((y - BRIGHT_FROM) / BRIGHTNESS_RAMP, 0.0, 1.0)
    out[INDEX["dark"]] = np.clip((DARK_FROM - y) / BRIGHTNESS_RAMP, 0.0, 1.0)
    for r, name in enumerate(REGIONS):
        sel = region == r
        if not sel.any():
            continue
        base = _REGION_BASE[name]
        c = counts[sel].sum(axis=0)
        out[base : base + _N_COL] = c / c.sum()
        out[base + _N_COL : base + _N_COL + _N_TEX] = flags[sel].mean(axis=0)
    return out


def as_dict(scores: np.ndarray, minimum: float = 0.0) -> dict[str, float]:
    """Vocabulary-ordered scores as ``{word: score}``, keeping the words above ``minimum``."""
    return {w.name: float(s) for w, s in zip(VOCABULARY, np.asarray(scores).tolist(), strict=True) if s > minimum}


# ------------------------------------------------------------------------------------------- per place
class PlaceWords:
    """A place's words: running sums of its frames' scores (``add``, O(vocabulary) per frame) and their count;
    ``scores`` are the means. ``from_totals`` continues from stored sums."""

    def __init__(self) -> None:
        self.totals = np.zeros(len(VOCABULARY), dtype=np.float64)
        self.frames = 0

    @classmethod
    def from_totals(cls, totals: Mapping[str, float], frames: int) -> PlaceWords:
        pw = cls()
        for name, t in totals.items():
            if name in INDEX:
                pw.totals[INDEX[name]] = float(t)
        pw.frames = int(frames)
        return pw

    def add(self, frame_scores: np.ndarray) -> None:
        self.totals += np.asarray(frame_scores, dtype=np.float64)
        self.frames += 1

    def scores(self) -> dict[str, float]:
        """``{word: mean score}`` of the words any frame of the place had (empty before the first frame)."""
        if self.frames == 0:
            return {}
        return as_dict(self.totals / self.frames)


def listed(scores: Mapping[str, float], states: Mapping[str, str] | None = None,
           minimum: float = LISTED_SCORE) -> list[tuple[str, float, str]]:
    """The words a place has, best first: ``(word, score, state)`` with state ``auto`` (score reaches
    ``minimum``) or ``pinned`` (an operator's: always listed, ranked first); ``hidden`` words never."""
    states = states or {}
    out = [(w, float(s), "auto") for w, s in scores.items() if s >= minimum and states.get(w) is None]
    out += [(w, float(scores.get(w, 0.0)), "pinned") for w, st in states.items() if st == "pinned" and w in WORDS]
    out.sort(key=lambda t: (t[2] != "pinned", -t[1], INDEX.get(t[0], 0)))
    return out


def _dominant(scores: Mapping[str, float], names: Iterable[str], region: str) -> str | None:
    best = max(names, key=lambda n: (scores.get(f"{n} {region}", 0.0), -INDEX[n]))
    return best if scores.get(f"{best} {region}", 0.0) >= DOMINANT_SCORE else None


def describe(scores: Mapping[str, float], hidden: Iterable[str] = ()) -> str | None:
    """The layout phrase of a place ("red above, grey floor; striped walls") from its word scores, None when no
    region has a dominant colour or texture. ``hidden`` words are left out."""
    hidden = set(hidden)
    s = {w: v for w, v in scores.items() if w not in hidden}
    top, mid, low = (_dominant(s, COLOURS, r) for r in REGIONS)
    parts: list[str] = []
    if top is not None and top == mid == low:
        parts.append(f"{top} all round")
    elif top is not None and top == mid:
        parts += [f"{top} above"] + ([f"{low} floor"] if low else [])
    elif mid is not None and mid == low:
        parts += ([f"{top} ceiling"] if top else []) + [f"{mid} below"]
    else:
        parts += [f"{c} {r}" for c, r in zip((top, mid, low), REGIONS, strict=True) if c is not None]
    textures = [f"{t} {r}" for r in REGIONS for t in PHRASE_TEXTURES]
    best = max(textures, key=lambda w: s.get(w, 0.0))  # ties: the first region, then PHRASE_TEXTURES order
    phrase = ", ".join(parts)
    if s.get(best, 0.0) >= DOMINANT_SCORE:
        phrase = f"{phrase}; {best}" if phrase else best
    return phrase or None
