"""Templates: Bresenham known answers, eq (9) sum, closed-form eq (4) vs quadrature."""

from __future__ import annotations

import numpy as np
import pytest

from starsmear.core.errors import StarsmearError
from starsmear.extract.template import (
    accumulate_template,
    bresenham_line,
    complex_template,
    complex_template_quadrature,
    round_half_away,
    simple_template,
    static_template,
)
from starsmear.sim.psf import trail_density as smeared_gaussian  # eq (4), closed form
from starsmear.sim.sensor import Sensor

STATIC = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]])   # hand-checkable, sum 8


def test_bresenham_known_lines():
    assert bresenham_line(0, 0, 0, 0).tolist() == [[0, 0]]
    assert bresenham_line(0, 0, 3, 0).tolist() == [[0, 0], [1, 0], [2, 0], [3, 0]]
    assert bresenham_line(0, 0, 0, 2).tolist() == [[0, 0], [0, 1], [0, 2]]
    assert bresenham_line(0, 0, 2, 2).tolist() == [[0, 0], [1, 1], [2, 2]]      # |k| = 1
    assert bresenham_line(0, 0, -2, 2).tolist() == [[0, 0], [-1, 1], [-2, 2]]   # k = -1
    # ties (exact half-way) step the minor axis: hand-traced error terms
    assert bresenham_line(0, 0, 4, 2).tolist() == [[0, 0], [1, 1], [2, 1], [3, 2], [4, 2]]
    assert bresenham_line(0, 0, -4, 1).tolist() == [[0, 0], [-1, 0], [-2, 1], [-3, 1], [-4, 1]]


def test_round_half_away():
    assert round_half_away([0.5, 1.5, -0.5, -2.5, 2.49]).tolist() == [1, 2, -1, -3, 2]


def test_accumulate_hand_checked_horizontal():
    # L = (2, 0): points (0,0),(1,0),(2,0); A = [[0,1,1,1,0],[1,5,6,5,1],[0,1,1,1,0]]
    # divmod by 3, the 4 missing units go to the largest remainders (2 at the
    # row-1 columns 1 and 3), then to the ties closest to the centre.
    w, n, pts, mid = accumulate_template(STATIC, (2.0, 0.0))
    assert n == 3 and mid == (2, 1)
    assert w.tolist() == [[0, 0, 1, 0, 0], [0, 2, 2, 2, 0], [0, 0, 1, 0, 0]]


def test_accumulate_single_point_is_static():
    w, n, _, mid = accumulate_template(STATIC, (0.3, -0.4))     # rounds to (0, 0)
    assert n == 1 and mid == (1, 1)
    assert np.array_equal(w, STATIC)


def test_accumulate_vertical_and_diagonal():
    w, n, _, _ = accumulate_template(STATIC, (0.0, 2.0))
    assert n == 3
    assert w.tolist() == np.array([[0, 0, 1, 0, 0], [0, 2, 2, 2, 0], [0, 0, 1, 0, 0]]).T.tolist()
    # |k| = 1: A = [[0,1,0,0],[1,4,2,0],[0,2,4,1],[0,0,1,0]], n = 2; the two
    # missing units go to the four tied remainders in raster order
    w, n, _, _ = accumulate_template(STATIC, (1.0, 1.0))
    assert n == 2
    assert w.tolist() == [[0, 1, 0, 0], [1, 2, 1, 0], [0, 1, 2, 0], [0, 0, 0, 0]]


@pytest.mark.parametrize("blur", [(0, 0), (0, 5), (5, 0), (-5, 0), (3, 3), (3, -3), (-7, 2),
                                  (13.2, 6.6), (-9.5, -9.5), (43, 0), (0.49, 17)])
def test_sum_preserved_and_sign_invariant(blur):
    st = static_template(Sensor(), flux_e=2e4)
    w, n, pts, _ = accumulate_template(st, blur)
    assert w.dtype.kind == "i" and w.sum() == st.sum()
    lx, ly = round_half_away(blur)
    assert n == max(abs(lx), abs(ly)) + 1
    w2, _, _, _ = accumulate_template(st, -np.asarray(blur, dtype=float))
    assert np.array_equal(w, w2)   # direction of the line does not matter


def test_negative_slope_mirrors_positive():
    st = static_template(Sensor(), flux_e=2e4)
    a = simple_template(st, (4, 2))
    b = simple_template(st, (-4, 2))
    assert a.sum() == b.sum() and a.shape == b.shape == (7, 7)
    assert sorted(a.ravel()) == sorted(b.ravel())


def test_crop_truncates_long_streak():
    st = static_template(Sensor(), flux_e=2e4)
    full, _, _, _ = accumulate_template(st, (13, 0))
    crop = simple_template(st, (13, 0), size_px=7)
    assert crop.shape == (7, 7) and crop.sum() < full.sum()
    assert np.all(crop[2:5] > 0)        # the streak fills the crop's central rows
    with pytest.raises(StarsmearError):
        simple_template(st, (3, 0), size_px=6)


def test_static_template_integers_and_saturation():
    s = Sensor()
    st = static_template(s, flux_e=2e4)
    assert st.dtype.kind == "i" and st.shape == (3, 3)
    assert st[1, 1] == st.max() and np.array_equal(st, st.T) and np.array_equal(st, st[::-1])
    assert static_template(s, flux_e=1e9).max() == s.max_dn
    c = static_template(s, flux_e=2e4, sampling="centre")
    assert c[1, 1] > st[1, 1]          # point sampling overestimates the peak


def test_smeared_gaussian_limits_and_flux():
    s = 0.98
    y, x = np.mgrid[-40:41, -40:41] * 0.25
    for b in [(0.0, 0.0), (1e-8, 0.0), (6.0, 3.0), (-10.0, 4.0)]:
        img = smeared_gaussian(x, y, b, s)
        assert abs(img.sum() * 0.0625 - 1.0) < 2e-3
    g = np.exp(-(x * x + y * y) / (2 * s * s)) / (2 * np.pi * s * s)
    assert np.allclose(smeared_gaussian(x, y, (1e-9, 0.0), s), g, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("blur", [(0.0, 0.0), (5.3, 2.1), (-3.0, 7.5), (13.0, 0.0)])
def test_complex_closed_form_equals_quadrature(blur):
    s = Sensor()
    a = complex_template(s, blur, flux_e=2e4)
    b = complex_template_quadrature(s, blur, flux_e=2e4)
    assert np.abs(a - b).max() <= 1     # integer grey levels; rounding at .5 only
