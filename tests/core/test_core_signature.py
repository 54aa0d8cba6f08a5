import numpy as np
import pytest
from core_images import checkerboard, flat, halves, noise, stripes

from semslam_core.patch_grid import PatchGrid, to_grey
from semslam_core.patch_signature import (
    SignatureConfig,
    coarseness,
    contrast,
    decimal_shift,
    direction_histograms,
    directionality,
    patch_signatures,
    tamura_raw,
)

G = PatchGrid()


def test_vertical_stripes_more_directional_than_noise():
    s = directionality(to_grey(stripes()), G)
    n = directionality(to_grey(noise()), G)
    assert s.min() > 0.95
    assert n.max() < 0.8
    assert s.min() > n.max()


def test_stripe_edges_fall_into_tamura_bin_8():
    # vertical stripes: horizontal gradient, dV = 0 -> theta = atan(0) + pi/2 = pi/2 -> bin 8 of 16
    h = direction_histograms(to_grey(stripes()), G)
    assert np.argmax(h, axis=1).tolist() == [8] * 40
    hh = direction_histograms(to_grey(stripes(vertical=False)), G)
    assert np.argmax(hh, axis=1).tolist() == [0] * 40


def test_coarse_checkerboard_coarser_than_fine():
    coarse = coarseness(to_grey(checkerboard(square=32)), G)
    fine = coarseness(to_grey(checkerboard(square=2)), G)
    assert coarse.min() > fine.max()
    assert fine.min() >= 2.0 and coarse.max() <= 32.0


def test_flat_patch_contrast_zero_and_no_direction():
    f = to_grey(flat())
    assert np.all(contrast(f, G) == 0.0)
    assert np.all(directionality(f, G) == 0.0)
    assert np.all(coarseness(f, G) == 2.0)


def test_contrast_bounds_and_known_values():
    # half 0 / half 255 inside every patch: sigma = 127.5, kurtosis 1 -> the maximum 127.5
    img = np.tile(((np.arange(80) // 40) * 255).astype(np.uint8), (480, 8))
    assert np.allclose(contrast(to_grey(img), G), 127.5, rtol=1e-4)
    # uniform noise: sigma^2 / mu4^0.25 = sigma / 1.8^0.25 for a uniform distribution
    c = contrast(to_grey(noise()), G)
    sigma = 256 / np.sqrt(12)
    assert np.allclose(c, sigma / 1.8**0.25, rtol=0.03)


def test_signatures_shape_range_and_fixed_scaling():
    frame = halves(stripes(), noise())
    s = patch_signatures(frame, G, SignatureConfig())
    assert s.shape == (40, 3) and s.dtype == np.float64
    assert s.min() >= 0.0 and s.max() <= 1.0
    # fixed scaling: a patch's signature does not depend on what else is in the frame
    s2 = patch_signatures(stripes(), G)
    assert np.allclose(s[[0, 1, 2, 8, 9, 10]], s2[[0, 1, 2, 8, 9, 10]])


def test_bgr_and_grey_give_the_same_tamura_signature():
    g = noise(seed=3)
    bgr = np.repeat(g[:, :, None], 3, axis=2)
    assert np.allclose(patch_signatures(g, G), patch_signatures(bgr, G))


def test_optional_channels():
    frame = np.zeros((480, 640, 3), np.uint8)
    frame[..., 2] = 255  # red
    frame[:, 320:] = (255, 0, 0)  # blue right half
    cfg = SignatureConfig(channels=("tamura", "hsv", "wavelet"))
    assert cfg.dim == 12
    s = patch_signatures(frame, G, cfg)
    assert s.shape == (40, 12) and s.min() >= 0 and s.max() <= 1
    hue_left, hue_right = s[0, 3], s[7, 3]
    assert hue_left == pytest.approx(0.0, abs=0.01) or hue_left == pytest.approx(1.0, abs=0.01)
    assert hue_right == pytest.approx(120 / 180, abs=0.01)
    assert s[0, 4] == pytest.approx(1.0)  # saturated
    assert np.allclose(s[0, 6:], 0.0)  # flat colour patch: no Haar energy
    w = patch_signatures(stripes(period=2), G, SignatureConfig(channels=("wavelet",)))
    assert w[:, 1].min() > 0.9  # level-1 HL band: columns alternate 0 / 255
    with pytest.raises(ValueError):
        SignatureConfig(channels=("colour",))


def test_spread_form_is_eq_4_18_as_printed():
    """Thesis directionality: sum (phi_m - phi_p)^2 H_D(m) with linear bin distance, 0 for one orientation."""
    s = directionality(to_grey(stripes()), G, form="spread")
    assert np.allclose(s, 0.0)
    h = direction_histograms(to_grey(noise()), G)
    phi = np.arange(16) * np.pi / 16
    expected = [np.sum((phi - phi[np.argmax(row)]) ** 2 * row) for row in h]
    got = directionality(to_grey(noise()), G, form="spread")
    assert np.allclose(got, expected)
    # isotropic: spread out, and above Tamura's [0, 1] where the peak bin is near 0 or pi (linear distance)
    assert got.min() > 0.5 and 2.0 < got.max() < (15 * np.pi / 16) ** 2
    assert np.all(directionality(to_grey(flat()), G, form="spread") == 0.0)  # no edge pixels
    with pytest.raises(ValueError):
        directionality(to_grey(noise()), G, form="sharpness")


def test_decimal_calibration_divides_by_100_and_clips():
    half = np.tile(((np.arange(80) // 40) * 255).astype(np.uint8), (480, 8))  # contrast 127.5 > 100
    for frame in (noise(), stripes(), flat(), half):
        cfg = SignatureConfig(tamura_scope="patch", directionality="spread", calibration="decimal")
        raw = tamura_raw(to_grey(frame), G, "patch", "spread")
        sig = patch_signatures(frame, G, cfg)
        assert np.array_equal(sig, np.clip(raw / 100.0, 0.0, 1.0))
    assert np.allclose(patch_signatures(half, G, SignatureConfig(calibration="decimal"))[:, 1], 1.0)  # clipped
    assert patch_signatures(flat(), G, SignatureConfig(calibration="decimal"))[0].tolist() == [0.02, 0.0, 0.0]
    # the thesis' Fig. 5.3 category means land where the thesis' ART saw them
    assert np.allclose(decimal_shift(np.array([[25.3993, 39.2325, 0.8743]])), [[0.253993, 0.392325, 0.008743]])


def test_signature_config_fields_are_checked_and_round_trip():
    cfg = SignatureConfig(("tamura", "hsv"), tamura_scope="patch", directionality="spread", calibration="decimal")
    assert SignatureConfig.from_dict(cfg.to_dict()) == cfg
    assert SignatureConfig().to_dict() == {"channels": ["tamura"], "tamura_scope": "frame",
                                           "directionality": "tamura", "calibration": "ranges"}
    for bad in ({"tamura_scope": "image"}, {"directionality": "sharp"}, {"calibration": "minmax"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SignatureConfig(**bad)
