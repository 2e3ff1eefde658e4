"""Spot models: the static Gaussian of eq (1) and the smeared spots of eqs (4) and (5).

All models follow one small protocol, :class:`SpotModel`: a total flux and
``draw(x0, y0, nx, ny)``, the electrons in each pixel of the ``ny x nx``
block whose first pixel centre is the integer pixel ``(x0, y0)``.  Pixel
coordinates follow the project convention (0-based, pixel centres at
integers, arrays ``[y, x]``).

Two pixel modes:

* ``integrated=True`` (default): the flux falling on each pixel, i.e. the
  Gaussian integrated over the pixel (differences of the normal CDF at the
  pixel edges, separable in x and y).  Conserves flux.
* ``integrated=False``: eq (1) literally, the Gaussian density *sampled* at
  the pixel centre (times the 1 px^2 pixel area).  Its sum differs from the
  flux by a factor that tends to 1 for sigma >> 1 px (for sigma = 0.98 px and
  a centred spot, the 3 x 3 block holds 0.2 % more than integrated).

Encircled energy: with the paper's 25 um rms radius on 18 um pixels
(sigma = 0.982 px) a spot centred on a pixel puts 76.3 % of its energy in
the 3 x 3 pixels around it ((2 Phi(1.5/sigma) - 1)^2), and 61 % when centred
on a pixel corner; the paper's ">80 %" would need sigma <= 0.89 px
(rms radius <= 22.7 um).

Smear, sign convention: our body rate omega moves a star near the boresight
by (dx, dy) = (-omega_y, +omega_x) * t * f_px (ds/dt = -omega x s); the
paper's eqs (4), (6) write (+omega_y, -omega_x).  Magnitudes agree.

* :class:`GaussianSpot`: eq (1).
* :class:`StraightTrail`: eq (4), the time average of a Gaussian moving
  uniformly along a straight segment, in closed form: a Gaussian across the
  motion times a difference of erfs along it.  This is a point density; with
  ``integrated=True`` it is integrated over each pixel by 4 x 4-point
  Gauss-Legendre quadrature (relative error ~1e-6 for sigma ~ 1 px).
* :class:`SampledTrail`: a weighted sum of static spots at given positions:
  eq (5) (``SampledTrail.from_segment(..., k=K)``: K spots of Ne/K each) and
  the sub-stepped true attitude path of :mod:`sim.smear`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.special import erf, ndtr

__all__ = ["SpotModel", "GaussianSpot", "StraightTrail", "SampledTrail",
           "gaussian_profile_1d", "encircled_energy_3x3"]

_SQRT2 = math.sqrt(2.0)
_SQRT2PI = math.sqrt(2.0 * math.pi)
# 4-point Gauss-Legendre on [-1/2, 1/2]
_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
_GL_X = _GL_X / 2.0
_GL_W = _GL_W / 2.0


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


def gaussian_profile_1d(centres_px: np.ndarray, mu_px: np.ndarray, sigma_px: float, *,
                        integrated: bool = True) -> np.ndarray:
    """1-D Gaussian weights of unit total at pixel centres (broadcasting).

    ``integrated``: Phi((c + 1/2 - mu)/sigma) - Phi((c - 1/2 - mu)/sigma);
    otherwise the density at c.
    """
    d = np.asarray(centres_px, dtype=float) - mu_px
    if integrated:
        return ndtr((d + 0.5) / sigma_px) - ndtr((d - 0.5) / sigma_px)
    return np.exp(-0.5 * (d / sigma_px) ** 2) / (_SQRT2PI * sigma_px)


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

    which tends to eq (1) as L -> 0.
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
        """Point density (e- per px^2) at (x, y)."""
        s = self.sigma_px
        L = self.length_px
        xm = 0.5 * (self.x_start_px + self.x_end_px)
        ym = 0.5 * (self.y_start_px + self.y_end_px)
        dx, dy = np.asarray(x, dtype=float) - xm, np.asarray(y, dtype=float) - ym
        if L < 1e-9 * s:
            return self.flux_e * np.exp(-0.5 * (dx * dx + dy * dy) / s ** 2) / (2 * np.pi * s * s)
        ex = (self.x_end_px - self.x_start_px) / L
        ey = (self.y_end_px - self.y_start_px) / L
        a = dx * ex + dy * ey
        b = -dx * ey + dy * ex
        across = np.exp(-0.5 * (b / s) ** 2) / (_SQRT2PI * s)
        along = (erf((a + L / 2) / (_SQRT2 * s)) - erf((a - L / 2) / (_SQRT2 * s))) / (2 * L)
        return self.flux_e * across * along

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
