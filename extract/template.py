"""Star-spot templates: static (eqs 1-3), Bresenham dynamic (eqs 6-9), integral (eq 4).

All templates here are small integer grey-level matrices indexed [y, x]
(the paper stores grey-level templates in the guide catalog).  The static and
complex templates are the one spot model of :mod:`sim.psf` (the renderer's):
the static one a :class:`sim.psf.GaussianSpot` drawn on the template grid
through the :class:`sim.psf.SpotModel` protocol, the complex one
:func:`sim.psf.trail_density` on the cached grid (the fewest numpy calls);
then eq (3).  The float profile that the streak-aware methods use is
:func:`sim.psf.trail_density` itself.

Streak vectors ``blur_px`` are end - start displacements (x, y) in px; see
:mod:`extract.context` for the sign convention.  Templates only depend on the
line, so (Lx, Ly) and (-Lx, -Ly) give the same template.

Integer division of eq (9)
--------------------------
The accumulated matrix A = sum_i M_tem[i] has sum n * S (S: sum of the static
template, n: number of Bresenham points).  Eq (9) divides by n.  Plain floor
division loses up to n - 1 grey levels per pixel, so we distribute the
remainders (largest-remainder rounding): q, r = divmod(A, n); the
(sum r) / n pixels with the largest r (ties: closest to the canvas centre,
then raster order) get q + 1.  The result is an integer matrix whose sum is
exactly S.  Only integer arithmetic is used.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..core.errors import StarsmearError
from ..sim.psf import GaussianSpot, SpotModel, trail_density
from ..sim.sensor import Sensor

__all__ = [
    "round_half_away",
    "static_template",
    "bresenham_line",
    "accumulate_template",
    "simple_template",
    "complex_template",
    "complex_template_quadrature",
]

def round_half_away(v) -> np.ndarray:
    """Round to the nearest integer, halves away from zero (int64)."""
    v = np.asarray(v, dtype=float)
    return (np.sign(v) * np.floor(np.abs(v) + 0.5)).astype(np.int64)


def _to_grey(electrons: np.ndarray, sensor: Sensor) -> np.ndarray:
    """Eq (3): I / Q * 2^m, rounded to integers, clipped at 2^m - 1."""
    grey = electrons / sensor.adc_gain_e_per_dn
    return np.minimum(np.floor(grey + 0.5), sensor.max_dn).astype(np.int64)


def _draw_centred(spot: SpotModel, size_px: int) -> np.ndarray:
    """Electrons of ``spot`` (centred on pixel (0, 0)) in the size x size block around it."""
    h = size_px // 2
    return spot.draw(-h, -h, size_px, size_px)


def static_template(sensor: Sensor, *, flux_e: float, size_px: int = 3,
                    sampling: str = "integrated") -> np.ndarray:
    """The stored static m x m grey-level template of eqs (1)-(3).

    Parameters
    ----------
    sensor : Sensor
        PSF sigma and ADC gain.
    flux_e : float
        Total photo-electrons Ne of the star (eq 2).
    size_px : int
        Odd template size m (3 in the paper).
    sampling : {"integrated", "centre"}
        Gaussian integrated over each pixel (flux-conserving) or sampled at
        pixel centres (the paper's eq 1 literally).

    Returns
    -------
    (m, m) int64 array
        Grey levels, centred on the spot.
    """
    if size_px < 1 or size_px % 2 == 0:
        raise StarsmearError(f"static template size must be odd, got {size_px}")
    if not flux_e > 0:
        raise StarsmearError("template flux must be positive")
    if sampling not in ("integrated", "centre"):
        raise StarsmearError(f"sampling must be 'integrated' or 'centre', got {sampling!r}")
    spot = GaussianSpot(x_px=0.0, y_px=0.0, sigma_px=sensor.psf_sigma_px, flux_e=flux_e,
                        integrated=sampling == "integrated")
    return _to_grey(_draw_centred(spot, size_px), sensor)


def bresenham_line(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """Pixels (n, 2) int64 as (x, y) of the Bresenham line from (x0, y0) to (x1, y1).

    All octants, both ends included, n = max(|dx|, |dy|) + 1; integers only.
    """
    x0, y0, x1, y1 = int(x0), int(y0), int(x1), int(y1)
    dx, sx = abs(x1 - x0), (1 if x0 < x1 else -1)
    dy, sy = -abs(y1 - y0), (1 if y0 < y1 else -1)
    err = dx + dy
    pts = []
    while True:
        pts.append((x0, y0))
        if x0 == x1 and y0 == y1:
            break
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x0 += sx
        if e2 <= dx:
            err += dx
            y0 += sy
    return np.array(pts, dtype=np.int64)


def _endpoints(lx: int, ly: int) -> tuple[int, int]:
    """End point (xe, ye) of eq (8) with (xs, ys) = (0, 0): ye - ys = |Ly| >= 0.

    With k = Ly / Lx, xe - xs = |Ly| / k = sign(Ly) Lx; the degenerate lines
    are Ly = 0 -> (|Lx|, 0) and Lx = Ly = 0 -> (0, 0) (a single point).
    """
    if ly == 0:
        return abs(lx), 0
    return (lx if ly > 0 else -lx), abs(ly)


def accumulate_template(static: np.ndarray, blur_px) -> tuple[np.ndarray, int, np.ndarray, tuple[int, int]]:
    """Eqs (6)-(9) before the crop: the dynamic template on its full canvas.

    Parameters
    ----------
    static : (m, m) int array
        Static template (grey levels).
    blur_px : (2,) array
        Streak vector (px); rounded half away from zero (eq 6's rounding).

    Returns
    -------
    w : (H, W) int64 array
        Eq (9) with sum-preserving integer division: ``w.sum() == static.sum()``.
    n : int
        Number of Bresenham points.
    points : (n, 2) int64
        Bresenham pixels (x, y) in canvas coordinates.
    mid : (int, int)
        Canvas pixel (x, y) of the line's midpoint, floor((xs + xe) / 2).
    """
    static = np.asarray(static)
    if static.ndim != 2 or static.shape[0] != static.shape[1] or static.shape[0] % 2 == 0:
        raise StarsmearError("static template must be an odd square matrix")
    if not np.issubdtype(static.dtype, np.integer) or np.any(static < 0):
        raise StarsmearError("static template must hold non-negative integers")
    m = static.shape[0]
    h = m // 2
    lx, ly = (int(v) for v in round_half_away(np.asarray(blur_px, dtype=float).reshape(2)))
    xe, ye = _endpoints(lx, ly)
    xmin = min(0, xe)
    pts = bresenham_line(0, 0, xe, ye)
    pts[:, 0] -= xmin          # canvas coordinates: x >= 0, y >= 0 (ye >= 0 always)
    pts += h
    acc = np.zeros((ye + m, abs(xe) + m), dtype=np.int64)
    for x, y in pts:
        acc[y - h:y + h + 1, x - h:x + h + 1] += static
    n = len(pts)
    q, r = np.divmod(acc, n)
    deficit = int(r.sum()) // n   # exact: acc.sum() == n * static.sum()
    if deficit:
        yy, xx = np.indices(acc.shape)
        d2 = (2 * yy - (acc.shape[0] - 1)) ** 2 + (2 * xx - (acc.shape[1] - 1)) ** 2
        order = np.lexsort((np.arange(acc.size), d2.ravel(), -r.ravel()))
        q.ravel()[order[:deficit]] += 1
    mid = ((0 - xmin + xe - xmin) // 2 + h, ye // 2 + h)
    return q, n, pts, mid


def _crop(a: np.ndarray, cx: int, cy: int, size: int) -> np.ndarray:
    """size x size crop of ``a`` centred on (cx, cy), zero padded."""
    h = size // 2
    out = np.zeros((size, size), dtype=a.dtype)
    y0, x0 = cy - h, cx - h
    ys, xs = max(0, y0), max(0, x0)
    ye, xe = min(a.shape[0], y0 + size), min(a.shape[1], x0 + size)
    out[ys - y0:ye - y0, xs - x0:xe - x0] = a[ys:ye, xs:xe]
    return out


def simple_template(static: np.ndarray, blur_px, *, size_px: int = 7) -> np.ndarray:
    """The paper's "simple" dynamic template: eqs (6)-(9) and the M x M crop.

    Parameters
    ----------
    static : (m, m) int array
        Static grey-level template (:func:`static_template`).
    blur_px : (2,) array
        Streak vector end - start (px).
    size_px : int
        Odd crop size M (7 in the paper).

    Returns
    -------
    (M, M) int64 array
        Centred on the line's midpoint (floor of the half-integer midpoint
        when |Lx| or |Ly| is odd).  Long lines are truncated by the crop.
    """
    if size_px < 1 or size_px % 2 == 0:
        raise StarsmearError(f"template size M must be odd, got {size_px}")
    w, _, _, (cx, cy) = accumulate_template(static, blur_px)
    return _crop(w, cx, cy, size_px)




@functools.lru_cache(maxsize=16)
def _grid(size_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre offsets (dx, dy) of an M x M template (cached, read-only)."""
    h = size_px // 2
    c = np.arange(-h, h + 1, dtype=float)
    dx, dy = np.meshgrid(c, c)      # dx varies along axis 1 (x), dy along axis 0
    dx.setflags(write=False)
    dy.setflags(write=False)
    return dx, dy


def complex_template(sensor: Sensor, blur_px, *, flux_e: float, size_px: int = 7) -> np.ndarray:
    """The paper's "complex" template: eq (4) in closed form, M x M grey levels.

    :func:`sim.psf.trail_density` (the density of :class:`sim.psf.StraightTrail`)
    evaluated at pixel centres (eq 4 is a density; the paper samples eq 1 at
    pixel centres too), centred exactly on the streak midpoint, converted
    to integer grey levels by eq (3), so its support (non-zero pixels) is
    defined as for the simple template.

    Parameters
    ----------
    sensor : Sensor
    blur_px : (2,) array
        Streak vector (px), not rounded.
    flux_e : float
        Nominal total flux of the template (electrons).
    size_px : int
        Odd size M.

    Returns
    -------
    (M, M) int64 array
    """
    if size_px < 1 or size_px % 2 == 0:
        raise StarsmearError(f"template size M must be odd, got {size_px}")
    dx, dy = _grid(size_px)
    dens = trail_density(dx, dy, np.asarray(blur_px, dtype=float).reshape(2),
                         sensor.psf_sigma_px)
    return _to_grey(flux_e * dens, sensor)


def complex_template_quadrature(sensor: Sensor, blur_px, *, flux_e: float,
                                size_px: int = 7) -> np.ndarray:
    """Eq (4) by numerical quadrature over time, pixel by pixel (slow reference).

    Same output as :func:`complex_template`; kept for the benchmark that shows
    the closed form is orders of magnitude faster, and as a test reference.
    """
    from scipy import integrate  # only here: 0.1 s of import the extractors need not pay

    b = np.asarray(blur_px, dtype=float).reshape(2)
    s = sensor.psf_sigma_px
    dx, dy = _grid(size_px)
    dens = np.empty_like(dx)

    def f(t, x, y):  # t in [-1/2, 1/2] of the exposure
        return math.exp(-((x - b[0] * t) ** 2 + (y - b[1] * t) ** 2) / (2 * s * s))

    for idx in np.ndindex(dx.shape):
        val, _ = integrate.quad(f, -0.5, 0.5, args=(dx[idx], dy[idx]), epsabs=1e-13,
                                epsrel=1e-11, limit=200)
        dens[idx] = val / (2 * math.pi * s * s)
    return _to_grey(flux_e * dens, sensor)
