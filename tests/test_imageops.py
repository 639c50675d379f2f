"""t2m.imageops: the one SH DC conversion, float -> uint8 (each rounding), RGB -> grey."""

import numpy as np
import pytest
import torch

from t2m import imageops
from t2m.errors import InputError
from t2m.imageops import SH_C0, rgb_to_grey, rgb_to_sh, sh_to_rgb, to_uint8

TOL_SH = 1e-12  # float64 round trip rgb -> f_dc -> rgb


def _float32_ties():
    """float32 x with fl32(x · 255) = k + 0.5 exactly, for some k."""
    x = np.float32((np.arange(255) + 0.5) / 255.0)
    return x[x * np.float32(255.0) == np.arange(255) + 0.5]


def test_sh_dc_constant_and_round_trip():
    assert abs(SH_C0 - 1.0 / (2.0 * np.sqrt(np.pi))) < 1e-17
    rgb = np.random.default_rng(0).random((50, 3))
    assert float(rgb_to_sh(np.array(0.5))) == 0.0 and float(sh_to_rgb(np.array(0.0))) == 0.5
    np.testing.assert_allclose(sh_to_rgb(rgb_to_sh(rgb)), rgb, rtol=0, atol=TOL_SH)
    t = torch.tensor(rgb, dtype=torch.float32)
    assert rgb_to_sh(t).dtype == torch.float32 and sh_to_rgb(rgb_to_sh(t)).dtype == torch.float32


def test_sh_dc_is_said_once():
    from t2m.io import ply
    from t2m.mapping import gaussians

    assert ply.SH_C0 is gaussians.SH_C0 is imageops.SH_C0
    assert gaussians.rgb_to_sh is rgb_to_sh and gaussians.sh_to_rgb is sh_to_rgb
    rgb = np.array([[0.1, 0.5, 0.9]])
    assert np.array_equal(ply.rgb_to_sh_dc(rgb), rgb_to_sh(rgb).astype(np.float32))


@pytest.mark.parametrize("rounding, expected", [
    ("half_even", [0, 0, 0, 1, 128, 255, 255]),
    ("half_up", [0, 0, 0, 1, 128, 255, 255]),
    ("floor", [0, 0, 0, 0, 127, 255, 255]),
    ("opencv", [26, 0, 0, 1, 128, 255, 255]),  # |x| 255: -0.1 -> 25.5 -> 26 (ties to even)
])
def test_to_uint8_values(rounding, expected):
    x = np.array([-0.1, 0.0, 0.2 / 255, 0.7 / 255, 0.5, 1.0, 1.2], np.float32)
    out = to_uint8(x, rounding)
    assert out.dtype == np.uint8 and out.shape == x.shape and out.tolist() == expected


def test_to_uint8_ties_and_float32_sum():
    ties = _float32_ties()
    assert len(ties) > 10
    k = np.floor(ties * np.float32(255.0)).astype(int)
    assert to_uint8(ties).tolist() == [v + (v % 2) for v in k]  # ties to even
    assert to_uint8(ties, "opencv").tolist() == to_uint8(ties).tolist()  # OpenCV also ties to even
    assert to_uint8(ties, "half_up").tolist() == (k + 1).tolist()
    # half_up rounds x 255 + 0.5 in the input's dtype: the float32 just below 0.5 / 255 sums to 1.0
    below = np.nextafter(np.float32(0.5), np.float32(0)) / np.float32(255.0)
    assert below * np.float32(255.0) < 0.5
    assert to_uint8(np.array([below]), "half_even").tolist() == [0]
    assert to_uint8(np.array([below]), "half_up").tolist() == [1]


def test_to_uint8_opencv_is_float32_arithmetic_and_takes_abs():
    x = np.array([-0.2, 0.5, 2.0])
    assert to_uint8(x, "opencv").tolist() == [51, 128, 255]
    assert to_uint8(x, "opencv").shape == (3,)


def test_to_uint8_refuses_unknown_rounding():
    with pytest.raises(InputError, match=r"^to_uint8: rounding must be one of \('half_even', 'half_up', 'floor', "
                                         r"'opencv'\), got 'nearest'$"):
        to_uint8(np.zeros(3), "nearest")


def test_rgb_to_grey():
    img = np.zeros((2, 3, 3))
    img[0, 0] = [1.0, 0.0, 0.0]
    img[0, 1] = [0.0, 1.0, 0.0]
    img[0, 2] = [1.0, 1.0, 1.0]
    g = rgb_to_grey(img)  # float64 goes to OpenCV as float32
    assert g.dtype == np.float32 and g.shape == (2, 3)
    np.testing.assert_allclose(g[0], [0.299, 0.587, 1.0], atol=1e-6)
    g8 = rgb_to_grey(to_uint8(img))
    assert g8.dtype == np.uint8 and g8[0].tolist() == [76, 150, 255]
    with pytest.raises(InputError, match=r"^rgb_to_grey: image must be \(H, W, 3\) RGB, got float64 \(2, 3\)$"):
        rgb_to_grey(np.zeros((2, 3)))


def test_specular_mask_bright_and_colourless_only():
    from t2m.imageops import specular_mask

    img = np.zeros((20, 20, 3), np.float32)
    img[...] = (0.7, 0.25, 0.2)  # tissue: red, saturated
    img[5, 5] = (0.98, 0.95, 0.93)  # a highlight: bright, white
    img[12, 12] = (0.99, 0.3, 0.3)  # bright but red: tissue, not specular
    img[15, 3] = (0.5, 0.5, 0.5)  # colourless but dark: not specular
    m = specular_mask(img, dilate_px=0)
    assert m.sum() == 1 and m[5, 5]
    grown = specular_mask(img, dilate_px=2)
    assert grown.sum() == 25 and grown[3:8, 3:8].all()
    assert np.array_equal(specular_mask(to_uint8(img)), grown)  # uint8 in, the same mask
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        specular_mask(img[..., 0])
