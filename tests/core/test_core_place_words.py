"""Place words (semslam_core.place_words) on synthetic images of known colours and textures: every documented
threshold, the regions (quadrant rows), the layout phrase, resolution independence and the per-place means."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from semslam_core import place_words as pw
from semslam_core.patch_grid import PatchGrid

G = PatchGrid()
H, W = 120, 160  # the analysis size: images made at it are analysed as they are


def solid(bgr, h=H, w=W) -> np.ndarray:
    return np.full((h, w, 3), bgr, dtype=np.uint8)


def hsv_pixel(h_deg: float, s: float, v: float, size=(H, W)) -> np.ndarray:
    """A uniform BGR image of the given HSV (OpenCV's 8-bit HSV, hue in degrees)."""
    hsv = np.full((1, 1, 3), (round(h_deg / 2) % 180, round(s * 255), round(v * 255)), dtype=np.uint8)
    return np.broadcast_to(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR), (*size, 3)).copy()


def grey_texture(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def score(scores: np.ndarray, word: str) -> float:
    return float(scores[pw.INDEX[word]])


# ------------------------------------------------------------------------------------------- colour
@pytest.mark.parametrize(("bgr", "name"), [
    ((0, 0, 230), "red"), ((0, 128, 255), "orange"), ((0, 230, 230), "yellow"), ((0, 200, 0), "green"),
    ((230, 0, 0), "blue"), ((255, 0, 128), "purple"), ((180, 105, 255), "pink"), ((190, 190, 255), "pink"),
    ((19, 69, 139), "brown"), ((20, 20, 20), "black"), ((240, 240, 240), "white"), ((128, 128, 128), "grey"),
])
def test_basic_colours(bgr, name):
    s = pw.frame_words(solid(bgr), G)
    assert score(s, name) == pytest.approx(1.0)
    assert pw.as_dict(s)[name] == pytest.approx(1.0)
    assert sum(score(s, c) for c in pw.COLOURS) == pytest.approx(1.0)
    assert all(score(s, f"{name} {r}") == pytest.approx(1.0) for r in pw.REGIONS)


@pytest.mark.parametrize(("hsv", "name"), [
    ((0, 0.9, 0.19), "black"), ((0, 0.9, 0.21), "red"),  # BLACK_V
    ((200, 0.19, 0.9), "white"), ((200, 0.21, 0.9), "blue"),  # GREY_S
    ((200, 0.1, 0.74), "grey"), ((200, 0.1, 0.76), "white"),  # WHITE_V
    ((0, 0.48, 0.9), "pink"), ((0, 0.52, 0.9), "red"), ((0, 0.4, 0.68), "red"),  # PINK_S, PINK_V
    ((30, 0.9, 0.58), "brown"), ((30, 0.9, 0.62), "orange"), ((55, 0.9, 0.5), "brown"),  # BROWN_V
    ((12, 0.9, 0.9), "red"), ((18, 0.9, 0.9), "orange"), ((38, 0.9, 0.9), "orange"), ((42, 0.9, 0.9), "yellow"),
    ((68, 0.9, 0.9), "yellow"), ((72, 0.9, 0.9), "green"), ((168, 0.9, 0.9), "green"), ((172, 0.9, 0.9), "blue"),
    ((258, 0.9, 0.9), "blue"), ((262, 0.9, 0.9), "purple"), ((288, 0.9, 0.9), "purple"),
    ((292, 0.9, 0.9), "pink"), ((342, 0.9, 0.9), "pink"), ((348, 0.9, 0.9), "red"),
])
def test_colour_thresholds(hsv, name):
    """Each side of every documented colour threshold (uniform images made in HSV)."""
    assert pw.COLOURS[int(pw.colour_names(hsv_pixel(*hsv))[0, 0])] == name
    assert pw.COLOURS[int(pw.name_colours(*hsv))] == name


def test_colour_table_equals_the_rules_for_every_hsv():
    """The lookup table is the documented rules (``name_colours``) for all 180 x 256 x 256 8-bit HSV values, and
    ``colour_names`` reads it at each pixel's HSV (OpenCV's conversion of a sample of colours)."""
    s, v = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    for h in range(180):
        key = h * pw._NSV + pw._S_CLASS[s].astype(int) * pw._NV + pw._V_CLASS[v]
        np.testing.assert_array_equal(pw._COLOUR_TABLE[key], pw.name_colours(2.0 * h, s / 255.0, v / 255.0))
    bgr = np.random.default_rng(3).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV).astype(np.float64)
    want = pw.name_colours(hsv[..., 0] * 2.0, hsv[..., 1] / 255.0, hsv[..., 2] / 255.0)
    np.testing.assert_array_equal(pw.colour_names(bgr), want)


def test_regions_are_quadrant_rows_and_the_layout_phrase():
    """5 patch rows split 2 / 1 / 2 (Fig. 4.7): ceiling, walls, floor."""
    img = solid((128, 128, 128))
    img[:48] = (0, 0, 220)  # rows 0-1: red
    img[48:72] = (220, 0, 0)  # row 2: blue
    s = pw.frame_words(img, G)
    assert score(s, "red ceiling") == score(s, "blue walls") == score(s, "grey floor") == pytest.approx(1.0)
    assert score(s, "red walls") == score(s, "blue floor") == 0.0
    assert score(s, "red") == pytest.approx(0.4) and score(s, "blue") == pytest.approx(0.2)
    assert pw.describe(pw.as_dict(s)) == "red ceiling, blue walls, grey floor; plain ceiling"  # ties: first region
    img[48:72] = (0, 0, 220)  # walls red too: the thesis' "go to the red room" example
    assert pw.describe(pw.as_dict(pw.frame_words(img, G))).startswith("red above, grey floor")
    assert pw.describe(pw.as_dict(pw.frame_words(solid((0, 200, 0)), G))).startswith("green all round")
    img[:48] = (128, 128, 128)
    assert pw.describe(pw.as_dict(pw.frame_words(img, G))).startswith("grey ceiling, red walls, grey floor")
    img[72:] = (0, 0, 220)
    assert pw.describe(pw.as_dict(pw.frame_words(img, G))).startswith("grey ceiling, red below")


def test_describe_thresholds_and_hidden_words():
    below = {"red ceiling": pw.DOMINANT_SCORE - 0.01, "red walls": 0.9}
    assert pw.describe(below) == "red walls"
    assert pw.describe({"red ceiling": 0.9, "red walls": 0.9}) == "red above"
    assert pw.describe({"red ceiling": 0.9, "red walls": 0.9}, hidden=["red walls"]) == "red ceiling"
    assert pw.describe({"striped walls": 0.5, "isotropic floor": 0.9}) == "striped walls"
    assert pw.describe({"red": 0.9}) is None


# ------------------------------------------------------------------------------------------- texture
RNG = np.random.default_rng(0)


def noise(sd: float, blur: float = 0.0, blur_y: float | None = None, h=H, w=W, seed=0) -> np.ndarray:
    n = np.random.default_rng(seed).standard_normal((h, w))
    if blur:
        n = cv2.GaussianBlur(n, (0, 0), sigmaX=blur, sigmaY=blur if blur_y is None else blur_y)
    return grey_texture(128 + sd * n / n.std())


def stripes(period: int, amplitude: int = 160, h=H, w=W, diagonal=False) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    coord = (xx + yy) if diagonal else xx
    return grey_texture(((coord // (period // 2)) % 2) * amplitude + (255 - amplitude) / 2)


def checker(square: int, amplitude: int = 160, h=H, w=W) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return grey_texture((((yy // square) + (xx // square)) % 2) * amplitude + (255 - amplitude) / 2)


def texture_words(img: np.ndarray, minimum: float = 0.9) -> set[str]:
    """The whole-frame texture words most patches carry."""
    s = pw.frame_words(img, G)
    return {t for t in pw.TEXTURES if score(s, t) >= minimum}


def test_stripes_are_striped_and_high_contrast():
    for period in (4, 8, 16):
        assert texture_words(stripes(period)) >= {"striped", "high contrast"}
        assert texture_words(stripes(period, diagonal=True)) >= {"striped", "high contrast"}
    assert "high contrast" not in texture_words(stripes(8, amplitude=60), 0.01)  # half-amplitude 30 < 40


def test_pixel_noise_is_fine_and_isotropic():
    assert texture_words(noise(30)) == {"fine", "isotropic"}  # contrast 0.76 * 30 = 23: neither low nor high
    # two orthogonal orientations (0.5): isotropic; the frame border's reflection doubles the corner squares
    assert texture_words(checker(2)) == {"isotropic", "high contrast"} and "fine" in texture_words(checker(2), 0.6)


def test_blurred_noise_is_coarse():
    assert "coarse" in texture_words(noise(60, blur=5), 0.8)
    assert "fine" not in texture_words(noise(60, blur=5), 0.01)


def test_grain_is_oriented():
    words = texture_words(noise(50, blur=3, blur_y=1), 0.7)
    assert "oriented" in words and "striped" not in words and "isotropic" not in words


def test_contrast_levels():
    assert texture_words(noise(2)) == {"plain"}  # sensor noise: contrast 1.5
    assert texture_words(noise(12)) == {"low contrast"}  # contrast 9: below TEXTURE_CONTRAST, no other words
    assert "high contrast" in texture_words(noise(70))  # contrast 53
    flat = pw.frame_words(solid((90, 90, 90)), G)
    assert score(flat, "plain") == 1.0 and sum(score(flat, t) for t in pw.TEXTURES) == 1.0


def test_texture_flags_thresholds():
    """Each side of the documented texture thresholds on raw Tamura rows [F_crs, F_con, F_dir]."""
    rows = np.array([
        [2.0, pw.PLAIN_CONTRAST - 0.1, 0.0], [2.0, pw.PLAIN_CONTRAST, 0.0],
        [2.0, pw.LOW_CONTRAST - 0.1, 0.9], [2.0, pw.LOW_CONTRAST, 0.9], [2.0, pw.HIGH_CONTRAST, 0.9],
        [pw.FINE_COARSENESS, 30.0, 0.5], [pw.FINE_COARSENESS + 0.1, 30.0, 0.5],
        [pw.COARSE_COARSENESS, 30.0, pw.ORIENTED_DIRECTIONALITY], [pw.COARSE_COARSENESS - 0.1, 30.0, 0.99],
        [20.0, pw.TEXTURE_CONTRAST - 0.1, 0.99], [8.0, 30.0, pw.STRIPED_DIRECTIONALITY - 0.01], [8.0, 30.0, 0.0],
    ])
    got = [{t for t, f in zip(pw.TEXTURES, row, strict=True) if f} for row in pw.texture_flags(rows)]
    assert got == [
        {"plain"}, {"low contrast"},
        {"low contrast", "fine", "oriented"}, {"fine", "oriented"}, {"high contrast", "fine", "oriented"},
        {"fine", "isotropic"}, {"isotropic"},
        {"coarse", "oriented"}, {"striped"},
        {"low contrast"}, {"oriented"}, set(),
    ]


def test_words_do_not_depend_on_the_camera_resolution():
    """A frame at 4x the analysis width gives the words of the same scene at that width."""
    small = np.zeros((H, W, 3), np.uint8)
    small[:48] = stripes(8)[:48]
    small[48:72] = (0, 0, 200)
    small[72:] = noise(12)[72:]
    big = cv2.resize(small, (4 * W, 4 * H), interpolation=cv2.INTER_NEAREST)
    a, b = pw.frame_words(small, G), pw.frame_words(big, G)
    np.testing.assert_allclose(a, b, atol=0.05)
    assert pw.analysis_image(big, G).shape == (H, W, 3)


def test_brightness():
    for level, bright, dark in ((0.7, 1.0, 0.0), (0.6, 1.0, 0.0), (0.525, 0.5, 0.0), (0.4, 0.0, 0.0),
                                (0.275, 0.0, 0.5), (0.2, 0.0, 1.0), (0.05, 0.0, 1.0)):
        s = pw.frame_words(solid(round(level * 255)), G)
        assert score(s, "bright") == pytest.approx(bright, abs=0.03), level
        assert score(s, "dark") == pytest.approx(dark, abs=0.03), level


@pytest.mark.parametrize("frame", [
    np.full((60, 80), 200, np.uint8),  # grey, narrower than the analysis width: used as it is
    np.full((480, 640), 50000, np.uint16),
    np.zeros((300, 400, 4), np.uint8),  # BGRA
    np.full((40, 2000, 3), 90, np.uint8),  # too flat to shrink to 160 wide: analysed as it is
    np.full((1080, 1920, 3), 90, np.uint8),  # 1920 -> 960 -> 480 -> 240 -> 160
])
def test_any_frame_shape(frame):
    s = pw.frame_words(frame, G)
    assert s.shape == (len(pw.VOCABULARY),) and s.dtype == np.float32
    assert np.all((s >= 0) & (s <= 1)) and sum(score(s, c) for c in pw.COLOURS) == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------- places
def test_place_scores_are_running_means():
    frames = [pw.frame_words(img, G) for img in (solid((0, 0, 220)), solid((220, 0, 0)), stripes(8))]
    place = pw.PlaceWords()
    for i, f in enumerate(frames, 1):
        place.add(f)
        want = np.mean(frames[:i], axis=0)
        got = place.scores()
        assert got == pytest.approx({w.name: float(v) for w, v in zip(pw.VOCABULARY, want, strict=True) if v > 0})
    again = pw.PlaceWords.from_totals({w: t for w, t in zip(pw.INDEX, place.totals, strict=True)}, place.frames)
    assert again.scores() == pytest.approx(place.scores())
    assert place.scores()["red"] == pytest.approx(1 / 3) and pw.PlaceWords().scores() == {}


def test_listed_words_pins_and_hides():
    scores = {"red": 0.6, "grey floor": 0.3, "blue": pw.LISTED_SCORE - 0.01, "striped": 0.9}
    assert pw.listed(scores) == [("striped", 0.9, "auto"), ("red", 0.6, "auto"), ("grey floor", 0.3, "auto")]
    got = pw.listed(scores, {"blue": "pinned", "striped": "hidden"})
    assert got == [("blue", pytest.approx(0.19), "pinned"), ("red", 0.6, "auto"), ("grey floor", 0.3, "auto")]


@pytest.mark.parametrize(("text", "word"), [
    ("Red", "red"), ("  gray   WALL ", "grey walls"), ("grey_floor", "grey floor"), ("high-contrast", "high contrast"),
    ("grey+floor", "grey floor"), ("grey%20floor", "grey floor"),
    ("striped ceiling", "striped ceiling"), ("Bright", "bright"),
])
def test_normalise_word(text, word):
    assert pw.normalise_word(text) == word


def test_unknown_words_say_what_is_known():
    with pytest.raises(ValueError, match=r"unknown word 'redd' \(did you mean 'red'"):
        pw.normalise_word("redd")
    with pytest.raises(ValueError, match="optionally followed by a region"):
        pw.normalise_word("kitchen")
    assert len(pw.VOCABULARY) == len(pw.WORDS) == 2 + 4 * (len(pw.COLOURS) + len(pw.TEXTURES))
