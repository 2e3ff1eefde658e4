"""The one spot model: the Gaussian of eq (1), pixel-integrated or point-sampled, and eq (4).

Every user of the spot draws it with the functions here: the renderer (the
profile tables and the direct profiles of :mod:`sim.smear`, and so the window
kernels of :mod:`sim._window_kernels`), the templates (:mod:`extract.template`),
the matched filters of ``streak`` and the full-frame detector, the
``mlfit`` model and the Cramer-Rao bound (:mod:`extract.model`,
:mod:`extract.crlb`).  Tested against independent references in
tests/test_physics_models.py: GalSim for the static pixel-integrated and
point-sampled spots, scipy quadrature of the moving Gaussian for eq (4).

* :func:`pixel_gaussian`: the 1-D weight of a pixel at offset o (pixel
  centre minus spot centre) from a unit-flux Gaussian of sigma s; the 2-D
  spot is separable, ``w(ox) w(oy)``.  Two pixel modes:

  - ``integrated=True`` (default): the flux falling on the pixel,
    Phi((o + 1/2) / s) - Phi((o - 1/2) / s).  Conserves flux.
  - ``integrated=False``: eq (1) literally, the density sampled at the
    pixel centre (times the 1 px^2 pixel area).  Its sum differs from the
    flux by a factor that tends to 1 for s >> 1 px (for s = 0.98 px and a
    centred spot, the 3 x 3 block holds 0.2 % more than integrated).

* :func:`pixel_gaussian_rows`: the integrated weights over a row of pixels
  and their derivative with respect to the spot centre (for fits and Fisher
  information), one normal CDF per pixel edge.
* :func:`trail_density`: eq (4) in closed form, the time average of a unit
  Gaussian moving uniformly along a straight segment: a Gaussian across the
  motion times a difference of erfs along it (a point density).

Pixel coordinates follow the project convention (0-based, pixel centres at
integers, arrays ``[y, x]``).

Encircled energy: with the paper's 25 um rms radius on 18 um pixels
(sigma = 0.982 px) a spot centred on a pixel puts 76.3 % of its energy in
the 3 x 3 pixels around it ((2 Phi(1.5/sigma) - 1)^2), and 61 % when centred
on a pixel corner; the paper's ">80 %" would need sigma <= 0.89 px
(rms radius <= 22.7 um).

Smear, sign convention: our body rate omega moves a star near the boresight
by (dx, dy) = (-omega_y, +omega_x) * t * f_px (ds/dt = -omega x s); the
paper's eqs (4), (6) write (+omega_y, -omega_x).  Magnitudes agree.

Spot objects, behind one small protocol (:class:`SpotModel`: a total flux,
``draw(x0, y0, nx, ny)`` and ``bounds()``), drawn with the functions above;
the templates of :mod:`extract.template` are drawn through it:

* :class:`GaussianSpot`: eq (1).
* :class:`StraightTrail`: eq (4); with ``integrated=True`` the density is
  integrated over each pixel by 4 x 4-point Gauss-Legendre quadrature
  (relative error ~1e-6 for sigma ~ 1 px).
* :class:`SampledTrail`: a weighted sum of static spots at given positions:
  eq (5) (``SampledTrail.from_segment(..., k=K)``: K spots of Ne/K each); the
  sub-stepped true attitude path of :mod:`sim.smear` is its vectorised form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numba import njit
from scipy.special import erf, ndtr

__all__ = ["SpotModel", "GaussianSpot", "StraightTrail", "SampledTrail", "pixel_gaussian",
           "pixel_gaussian_rows", "trail_density", "trail_density_grid",
           "trail_autocorrelation_grid", "gaussian_profile_1d",
           "encircled_energy_3x3", "STATIC_LENGTH_PX"]

_SQRT2 = math.sqrt(2.0)
_SQRT2PI = math.sqrt(2.0 * math.pi)
_INV_SQRT2PI = 1.0 / _SQRT2PI
# 4-point Gauss-Legendre on [-1/2, 1/2]
_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
_GL_X = _GL_X / 2.0
_GL_W = _GL_W / 2.0

#: A trail shorter than this (px) is a static spot in :func:`trail_density`
#: (the closed form's relative difference from eq (1) is ~(L / sigma)^2 / 24).
STATIC_LENGTH_PX = 1e-6


@runtime_checkable
class SpotModel(Protocol):
    """What every spot model offers."""

    flux_e: float

    def draw(self, x0: int, y0: int, nx: int, ny: int) -> np.ndarray:
        """Electrons in the pixels ``[y0:y0+ny, x0:x0+nx]``, shape (ny, nx)."""
        ...  # pragma: no cover

    def bounds(self, *, nsigma: float = 6.0) -> tuple[int, int, int, int]:
        """Integer pixel box ``(x0, y0, nx, ny)`` holding all but ~1e-9 of the flux."""
        ...  # pragma: no cover


def pixel_gaussian(offset_px, sigma_px: float, *, integrated: bool = True) -> np.ndarray:
    """1-D weight of the pixels at ``offset_px`` (pixel centre - spot centre) of a unit Gaussian.

    Parameters
    ----------
    offset_px : array
        Offsets (px), any shape.
    sigma_px : float
        Gaussian sigma (px).
    integrated : bool
        Pixel-integrated, Phi((o + 1/2) / s) - Phi((o - 1/2) / s) (default),
        or the density at the pixel centre, exp(-o^2 / 2 s^2) / (sqrt(2 pi) s).

    Returns
    -------
    float64 array of the shape of ``offset_px``; the 2-D spot is the outer
    product of the x and y weights.
    """
    o = np.asarray(offset_px, dtype=float)
    if integrated:
        return ndtr((o + 0.5) / sigma_px) - ndtr((o - 0.5) / sigma_px)
    return np.exp(-0.5 * (o / sigma_px) ** 2) / (_SQRT2PI * sigma_px)


def pixel_gaussian_rows(d_px, npx: int, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The pixel-integrated :func:`pixel_gaussian` over a row of pixels, and its slope.

    Over the pixels 0 .. npx - 1 of spots at ``d_px``: w[..., i] =
    ``pixel_gaussian(i - d, sigma_px)``, evaluated once per pixel edge (the
    upper edge of pixel i is the lower edge of pixel i + 1: npx + 1 normal
    CDFs instead of 2 npx; equal to the pointwise evaluation to rounding,
    < 1e-15, tested), and dw = d w / d d, the derivative with respect to the
    spot centre: -(phi((i - d + 1/2) / s) - phi((i - d - 1/2) / s)) / s, the
    difference of the Gaussian density at the pixel's two edges (1 / px).

    Parameters
    ----------
    d_px : array (...)
        Spot centres in row coordinates (pixel centres at 0, 1, ...).
    npx : int
    sigma_px : float

    Returns
    -------
    w, dw : (..., npx) float64 arrays
    """
    e = np.arange(npx + 1, dtype=float) - 0.5
    u = (e - np.asarray(d_px, dtype=float)[..., None]) / sigma_px
    cdf = ndtr(u)
    u *= u
    u *= -0.5
    pdf = np.exp(u, out=u)
    w = cdf[..., 1:] - cdf[..., :-1]
    dw = pdf[..., :-1] - pdf[..., 1:]
    dw *= _INV_SQRT2PI / sigma_px
    return w, dw


def trail_density(dx, dy, blur_px, sigma_px: float) -> np.ndarray:
    """Eq (4) in closed form: time-averaged unit-flux Gaussian, density per px^2.

    The centre moves uniformly from -blur/2 to +blur/2 about the
    mid-exposure position; (dx, dy) are offsets from that position.  Along the
    motion the average is an erf difference, across it a Gaussian:

        I = exp(-p^2 / 2 s^2) / (sqrt(2 pi) s)
            * [erf((a + L/2) / (sqrt2 s)) - erf((a - L/2) / (sqrt2 s))] / (2 L)

    with a, p the along- and across-track offsets and L = |blur|; a trail
    shorter than :data:`STATIC_LENGTH_PX` is the static Gaussian of eq (1).

    Parameters
    ----------
    dx, dy : arrays (broadcastable)
        Offsets (px).
    blur_px : (2,) or (..., 2) array
        Streak vectors end - start, broadcastable against dx[..., None].
    sigma_px : float

    One streak vector (shape (2,)) takes a path with fewer numpy calls (the
    cost on a small grid is call overhead); it performs the same floating-point
    operations on every element, so both paths give the same numbers.
    """
    dx = np.asarray(dx, dtype=float)
    dy = np.asarray(dy, dtype=float)
    b = np.asarray(blur_px, dtype=float)
    s = float(sigma_px)
    if b.shape == (2,):
        return _trail_density_one(dx, dy, float(b[0]), float(b[1]), s)
    bx, by = b[..., 0], b[..., 1]
    L = np.hypot(bx, by)
    small = L < STATIC_LENGTH_PX
    Ls = np.where(small, 1.0, L)
    ux = np.where(small, 1.0, bx / Ls)
    uy = np.where(small, 0.0, by / Ls)
    a = dx * ux + dy * uy
    p = -dx * uy + dy * ux
    across = np.exp(-p * p / (2 * s * s)) / (_SQRT2PI * s)
    half = 0.5 * np.where(small, 0.0, L)
    along_streak = (erf((a + half) / (_SQRT2 * s)) - erf((a - half) / (_SQRT2 * s))) / (2 * Ls)
    along_point = np.exp(-a * a / (2 * s * s)) / (_SQRT2PI * s)
    return across * np.where(small, along_point, along_streak)


def _trail_density_one(dx, dy, bx: float, by: float, s: float) -> np.ndarray:
    """:func:`trail_density` for one streak vector: the same numbers, fewer numpy calls.

    Rewritten only with identities that are exact in floating point: for a
    static spot a = dx * 1 + dy * 0 = dx and p = -dx * 0 + dy * 1 = dy; and
    (-u) v = u (-v), (-u) / c = u / (-c) (rounding is symmetric in sign).
    """
    c = 2 * s * s
    if float(np.hypot(bx, by)) < STATIC_LENGTH_PX:
        return (np.exp(dy * dy / -c) / (_SQRT2PI * s)) * (np.exp(dx * dx / -c) / (_SQRT2PI * s))
    L = float(np.hypot(bx, by))
    ux, uy = bx / L, by / L
    a = dx * ux + dy * uy
    p = dx * -uy + dy * ux
    p *= p
    p /= -c
    across = np.exp(p, out=p)
    across /= _SQRT2PI * s
    half = 0.5 * L
    k = _SQRT2 * s
    along = erf((a + half) / k)
    along -= erf((a - half) / k)
    along /= 2 * L
    across *= along
    return across


#: offsets (in sigmas, across the streak or beyond its ends) past which
#: :func:`trail_density_grid` writes 0: the density there is below exp(-32) = 1.3e-14 of its peak
TRAIL_CUTOFF_SIGMA = 8.0


def trail_density_grid(grid_px: np.ndarray, shifts_px: np.ndarray, blur_px, sigma_px: float,
                       *, divide_by: float = 1.0, out: np.ndarray | None = None) -> np.ndarray:
    """:func:`trail_density` on a square grid, for many sub-pixel shifts, compiled.

    ``out[n, r, c]`` is ``trail_density(grid[c] - shifts[n, 0], grid[r] - shifts[n, 1])``:
    the streak's density on the grid with its midpoint at ``shifts[n]`` (the full-frame
    detector's table of responses at sub-pixel phases).  The same formula, evaluated point
    by point; points more than :data:`TRAIL_CUTOFF_SIGMA` sigmas from the streak (across
    it, or beyond an end) are 0, and each row is visited only over the columns of that
    band, so the cost grows with the band's area, not the grid's.  Agrees with
    :func:`trail_density` to 1e-12 of its peak (tests/test_physics_models.py).

    Parameters
    ----------
    grid_px : (G,) array
        Ascending, evenly spaced offsets (px), the same along x and y.
    shifts_px : (S, 2) array
        The streak's midpoints (x, y) (px).
    blur_px : (2,) array
    sigma_px : float
    divide_by : float
        Each value divided by it (before ``out``'s dtype is applied).
    out : (S, G, G) array of zeros, optional
        Filled instead of a new float64 array (any dtype, any strides: e.g. a view of
        the grids side by side).

    Returns
    -------
    (S, G, G) array: ``out``, or a new float64 one
    """
    g, sh, out = _grid_args("trail_density_grid", grid_px, shifts_px, out)
    b = np.asarray(blur_px, dtype=float).reshape(2)
    _trail_grid(g, sh, float(b[0]), float(b[1]), float(sigma_px), TRAIL_CUTOFF_SIGMA,
                STATIC_LENGTH_PX, float(divide_by), 0.0, (0.0, 0.0, 0.0), _NO_TABLE, _NO_TABLE,
                out)
    return out


def _grid_args(name, grid_px, shifts_px, out):
    g = np.ascontiguousarray(grid_px, dtype=float)
    sh = np.ascontiguousarray(np.reshape(shifts_px, (-1, 2)), dtype=float)
    if len(g) > 1 and not np.allclose(np.diff(g), g[1] - g[0], rtol=0, atol=1e-12 * len(g)):
        raise ValueError(f"{name} needs an evenly spaced grid")
    if out is None:
        out = np.zeros((len(sh), len(g), len(g)))
    elif out.shape != (len(sh), len(g), len(g)):
        raise ValueError(f"{name}: out has shape {out.shape}, not {(len(sh), len(g), len(g))}")
    return g, sh, out


def trail_autocorrelation_grid(grid_px: np.ndarray, shifts_px: np.ndarray, blur_px,
                               sigma_px: float, *, divide_by: float = 1.0,
                               out: np.ndarray | None = None) -> np.ndarray:
    """The trail's autocorrelation C(w) = integral of T(x) T(x - w) d^2x, in closed form.

    T is :func:`trail_density` (eq (4)).  The product of two unit Gaussians of sigma s
    integrates to one of sigma s' = sqrt(2) s, and the difference of two uniform
    positions along a streak of length L has the triangular density (L - |t|) / L^2, so

        C(w) = exp(-p^2 / 2 s'^2) / (sqrt(2 pi) s')
               * [R(a + L) - 2 R(a) + R(a - L)] / L^2,   R(t) = t Phi(t / s') + s' phi(t / s')

    (a, p: w along and across the streak; a static spot: the Gaussian of sigma s' in
    both).  This is the matched filter's response to a star (the detector's kernel is the
    sampled trail): the pixel sum of T(n) T(n - w) differs from the integral by the
    aliased terms of Poisson's summation formula, exp(-pi^2 s^2) each (7.7e-5 at
    s = 0.98 px; tested).  Laid out as :func:`trail_density_grid`: ``out[n, r, c]`` =
    C(grid[c] - shifts[n, 0], grid[r] - shifts[n, 1]) / ``divide_by``, 0 beyond
    :data:`TRAIL_CUTOFF_SIGMA` s' across the streak or past its ends (|a| > L); compiled.
    """
    g, sh, out = _grid_args("trail_autocorrelation_grid", grid_px, shifts_px, out)
    b = np.asarray(blur_px, dtype=float).reshape(2)
    s2 = _SQRT2 * float(sigma_px)
    L = float(np.hypot(b[0], b[1]))
    streak = L >= STATIC_LENGTH_PX
    # the two factors tabulated (exactly, in float64) every 1/64 px and read by linear
    # interpolation: its error, h^2 / 8 max|f''| (f''/f <= 1/s2^2), is below 1.5e-5 of the
    # peak for each factor, 3e-5 for the product: under half the aliasing above (tested)
    h = 1.0 / 64
    pmax = TRAIL_CUTOFF_SIGMA * s2
    amax = (L if streak else 0.0) + pmax
    ta = np.arange(-int(math.ceil(amax / h)) - 1, int(math.ceil(amax / h)) + 2) * h
    tp = np.arange(-int(math.ceil(pmax / h)) - 1, int(math.ceil(pmax / h)) + 2) * h
    across = np.exp(tp * tp / (-2 * s2 * s2)) / (_SQRT2PI * s2)
    if streak:
        def ramp(t):  # the ramp max(t, 0) blurred by the Gaussian of s2 (beyond +-cut s2
            r = np.maximum(t, 0.0)  # it is the ramp itself, to < 1e-15 s2)
            m = np.abs(t) < pmax
            z = t[m] / s2
            r[m] = t[m] * ndtr(z) + s2 * np.exp(-0.5 * z * z) / _SQRT2PI
            return r
        along = (ramp(ta + L) - 2 * ramp(ta) + ramp(ta - L)) / (L * L)
    else:
        along = np.exp(ta * ta / (-2 * s2 * s2)) / (_SQRT2PI * s2)
    _trail_grid(g, sh, float(b[0]), float(b[1]), s2, TRAIL_CUTOFF_SIGMA, STATIC_LENGTH_PX,
                float(divide_by), (L if streak else 0.0), (float(ta[0]), float(tp[0]), h),
                along, across, out)
    return out


_NO_TABLE = np.zeros(0)


@njit(inline="always")
def _lerp(tab, t0, h, t):
    """Linear interpolation of tab (sampled every h from t0) at t."""
    f = (t - t0) / h
    i = int(f)
    f -= i
    return tab[i] + (tab[i + 1] - tab[i]) * f


@njit(cache=True, fastmath=False)
def _trail_grid(g, sh, bx, by, s, cut, static, div, half_auto, t0h, along_tab, across_tab,
                out):
    """The density of the trail on the grid, or (``along_tab`` not empty) the product of
    the tabulated factors of its autocorrelation (sigma s, along the streak a triangle of
    half-width ``half_auto``; ``t0h``: the tables' first offsets and step)."""
    auto = along_tab.shape[0] > 0
    L = math.hypot(bx, by)
    small = L < static
    ux, uy = (1.0, 0.0) if small else (bx / L, by / L)
    half = half_auto if auto else (0.0 if small else 0.5 * L)
    c = 2.0 * s * s
    k = math.sqrt(2.0) * s
    norm = 1.0 / (math.sqrt(2.0 * math.pi) * s)
    pmax = cut * s
    amax = half + cut * s
    n = g.shape[0]
    step = g[1] - g[0] if n > 1 else 1.0
    for m in range(sh.shape[0]):
        sx, sy = sh[m, 0], sh[m, 1]
        for r in range(n):
            dy = g[r] - sy
            # the columns of this row within the band, a little widened (every point is
            # still tested below): |a| <= amax and |p| <= pmax bound dx
            lo, hi = -math.inf, math.inf
            if abs(ux) > 1e-12:
                e0, e1 = (-amax - dy * uy) / ux, (amax - dy * uy) / ux
                lo, hi = max(lo, min(e0, e1)), min(hi, max(e0, e1))
            elif abs(dy * uy) > amax:
                continue
            if abs(uy) > 1e-12:
                e0, e1 = (dy * ux - pmax) / uy, (dy * ux + pmax) / uy
                lo, hi = max(lo, min(e0, e1)), min(hi, max(e0, e1))
            elif abs(dy * ux) > pmax:
                continue
            if lo > hi:
                continue
            q0 = max(0, int(math.floor((lo + sx - g[0]) / step)) - 1)
            q1 = min(n - 1, int(math.ceil((hi + sx - g[0]) / step)) + 1)
            for q in range(q0, q1 + 1):
                dx = g[q] - sx
                a = dx * ux + dy * uy
                p = dx * -uy + dy * ux
                if abs(p) > pmax or abs(a) > amax:
                    continue
                if auto:
                    out[m, r, q] = (_lerp(across_tab, t0h[1], t0h[2], p)
                                    * _lerp(along_tab, t0h[0], t0h[2], a) / div)
                    continue
                across = math.exp(p * p / -c) * norm
                if small:
                    along = math.exp(a * a / -c) * norm
                else:
                    along = (math.erf((a + half) / k) - math.erf((a - half) / k)) / (2 * L)
                out[m, r, q] = across * along / div


def gaussian_profile_1d(centres_px: np.ndarray, mu_px: np.ndarray, sigma_px: float, *,
                        integrated: bool = True) -> np.ndarray:
    """1-D Gaussian weights of unit total at pixel centres (broadcasting).

    :func:`pixel_gaussian` of the offsets ``centres_px - mu_px``.
    """
    return pixel_gaussian(np.asarray(centres_px, dtype=float) - mu_px, sigma_px,
                          integrated=integrated)


def encircled_energy_3x3(sigma_px: float, *, dx: float = 0.0, dy: float = 0.0) -> float:
    """Fraction of a Gaussian spot's flux in the 3 x 3 pixels around the nearest pixel.

    ``dx, dy``: offset of the spot centre from that pixel's centre (px).
    """
    def one(d):
        return ndtr((1.5 - d) / sigma_px) - ndtr((-1.5 - d) / sigma_px)
    return float(one(dx) * one(dy))


def _box(xs, ys, sigma, nsigma):
    x0 = int(math.floor(float(np.min(xs)) - nsigma * sigma))
    y0 = int(math.floor(float(np.min(ys)) - nsigma * sigma))
    x1 = int(math.ceil(float(np.max(xs)) + nsigma * sigma))
    y1 = int(math.ceil(float(np.max(ys)) + nsigma * sigma))
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1


@dataclass(frozen=True, kw_only=True)
class GaussianSpot:
    """Static circular Gaussian spot, eq (1).

    Parameters
    ----------
    x_px, y_px : float
        Centre.
    sigma_px : float
        Gaussian sigma (``Sensor.psf_sigma_px`` = rms radius / sqrt 2).
    flux_e : float
        Total electrons.
    integrated : bool
        Pixel-integrated (default) or point-sampled at pixel centres.
    """

    x_px: float
    y_px: float
    sigma_px: float
    flux_e: float
    integrated: bool = True

    @classmethod
    def from_rms_radius(cls, x_px: float, y_px: float, *, rms_radius_px: float, flux_e: float,
                        integrated: bool = True) -> GaussianSpot:
        """A spot specified by its rms radius sqrt(<r^2>) = sqrt(2) sigma."""
        return cls(x_px=x_px, y_px=y_px, sigma_px=rms_radius_px / _SQRT2, flux_e=flux_e,
                   integrated=integrated)

    def bounds(self, *, nsigma: float = 6.0):
        return _box([self.x_px], [self.y_px], self.sigma_px, nsigma)

    def draw(self, x0: int, y0: int, nx: int, ny: int) -> np.ndarray:
        gx = gaussian_profile_1d(np.arange(x0, x0 + nx), self.x_px, self.sigma_px,
                                 integrated=self.integrated)
        if (y0, ny, self.y_px) == (x0, nx, self.x_px):  # a centred square block
            gy = gx
        else:
            gy = gaussian_profile_1d(np.arange(y0, y0 + ny), self.y_px, self.sigma_px,
                                     integrated=self.integrated)
        return self.flux_e * np.outer(gy, gx)


@dataclass(frozen=True, kw_only=True)
class StraightTrail:
    """Closed form of eq (4): a Gaussian moving uniformly from start to end.

    Point density at r = c + a e + b e_perp (c: midpoint, e: unit direction,
    L: length)::

        I = Ne / (2 L) * exp(-b^2 / 2 sigma^2) / (sqrt(2 pi) sigma)
            * [erf((a + L/2) / (sqrt 2 sigma)) - erf((a - L/2) / (sqrt 2 sigma))]

    which tends to eq (1) as L -> 0 (:func:`trail_density`).
    """

    x_start_px: float
    y_start_px: float
    x_end_px: float
    y_end_px: float
    sigma_px: float
    flux_e: float
    integrated: bool = True

    @classmethod
    def from_rate(cls, x_mid_px: float, y_mid_px: float, *, rate_rad_s, exposure_s: float,
                  focal_length_px: float, sigma_px: float, flux_e: float,
                  integrated: bool = True) -> StraightTrail:
        """Eq (6) trail of a star near the boresight: displacement (-wy, +wx) T f."""
        wx, wy = float(rate_rad_s[0]), float(rate_rad_s[1])
        lx, ly = -wy * exposure_s * focal_length_px, wx * exposure_s * focal_length_px
        return cls(x_start_px=x_mid_px - lx / 2, y_start_px=y_mid_px - ly / 2,
                   x_end_px=x_mid_px + lx / 2, y_end_px=y_mid_px + ly / 2,
                   sigma_px=sigma_px, flux_e=flux_e, integrated=integrated)

    @property
    def length_px(self) -> float:
        return math.hypot(self.x_end_px - self.x_start_px, self.y_end_px - self.y_start_px)

    def bounds(self, *, nsigma: float = 6.0):
        return _box([self.x_start_px, self.x_end_px], [self.y_start_px, self.y_end_px],
                    self.sigma_px, nsigma)

    def density(self, x, y) -> np.ndarray:
        """Point density (e- per px^2) at (x, y): ``flux_e`` x :func:`trail_density`."""
        xm = 0.5 * (self.x_start_px + self.x_end_px)
        ym = 0.5 * (self.y_start_px + self.y_end_px)
        blur = (self.x_end_px - self.x_start_px, self.y_end_px - self.y_start_px)
        return self.flux_e * trail_density(np.asarray(x, dtype=float) - xm,
                                           np.asarray(y, dtype=float) - ym, blur, self.sigma_px)

    def draw(self, x0: int, y0: int, nx: int, ny: int) -> np.ndarray:
        xc = np.arange(x0, x0 + nx, dtype=float)
        yc = np.arange(y0, y0 + ny, dtype=float)
        if not self.integrated:
            return self.density(xc[None, :], yc[:, None])
        out = np.zeros((ny, nx))
        for ox, wx in zip(_GL_X, _GL_W):
            for oy, wy in zip(_GL_X, _GL_W):
                out += wx * wy * self.density(xc[None, :] + ox, yc[:, None] + oy)
        return out


@dataclass(frozen=True, kw_only=True)
class SampledTrail:
    """A weighted sum of static Gaussian spots (eq 5, or a sub-stepped attitude path).

    Parameters
    ----------
    x_px, y_px : (K,) arrays
        Spot centres.
    weights : (K,) array
        Fractions of the flux per spot (summing to 1 for a complete exposure).
    sigma_px, flux_e, integrated
        As :class:`GaussianSpot`.
    """

    x_px: np.ndarray
    y_px: np.ndarray
    weights: np.ndarray
    sigma_px: float
    flux_e: float
    integrated: bool = True

    def __post_init__(self):
        for name in ("x_px", "y_px", "weights"):
            object.__setattr__(self, name, np.atleast_1d(np.asarray(getattr(self, name), float)))
        if not (self.x_px.shape == self.y_px.shape == self.weights.shape):
            raise ValueError("x_px, y_px and weights must have the same length")

    @classmethod
    def from_segment(cls, x_start_px: float, y_start_px: float, x_end_px: float,
                     y_end_px: float, *, k: int, sigma_px: float, flux_e: float,
                     integrated: bool = True) -> SampledTrail:
        """Eq (5): K spots of Ne/K at the midpoints of K equal parts of the segment."""
        f = (np.arange(k) + 0.5) / k
        return cls(x_px=x_start_px + f * (x_end_px - x_start_px),
                   y_px=y_start_px + f * (y_end_px - y_start_px),
                   weights=np.full(k, 1.0 / k), sigma_px=sigma_px, flux_e=flux_e,
                   integrated=integrated)

    def bounds(self, *, nsigma: float = 6.0):
        return _box(self.x_px, self.y_px, self.sigma_px, nsigma)

    def draw(self, x0: int, y0: int, nx: int, ny: int) -> np.ndarray:
        gx = gaussian_profile_1d(np.arange(x0, x0 + nx)[None, :], self.x_px[:, None],
                                 self.sigma_px, integrated=self.integrated)  # (K, nx)
        gy = gaussian_profile_1d(np.arange(y0, y0 + ny)[None, :], self.y_px[:, None],
                                 self.sigma_px, integrated=self.integrated)  # (K, ny)
        return self.flux_e * (gy.T * self.weights) @ gx
