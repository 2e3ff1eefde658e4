"""Fast path: render only N x N tracking windows, statistically identical to cropping a frame.

Windows are placed so that the centre (x, y) lies in the middle pixel (odd
N) or within half a pixel of the middle (even N):
``origin = floor(centre - (N - 1) / 2 + 1/2)``.  A window not fully on the
detector is **dropped** (every window has the same size; ``index`` says which
requested centres were kept).

Star signal: the same spot model as the full frame (the path at the time-quadrature
nodes of :func:`sim.smear.smear_paths`, the tabulated pixel-integrated profiles of
:mod:`sim.smear`), but evaluated only on the window pixels, by the compiled
kernels of :mod:`sim._window_kernels`.  Every star whose path (ends and
middle, grown by 6 sigma + 2 px) comes near a window is a candidate; its
pixels at the nodes are those of :func:`sim.smear.smear_paths`.  For every
(star, window) pair whose spot box (+-6 sigma around the path, as in the
full frame) meets the window, each sub-step's x and y profiles are taken
over the columns and rows of the box inside the window (the very numbers of
the full frame's tables), and the pair's patch is ``sum_k gy_k (x) gx_k`` =
one float64 matrix product.  The nodes are the full frame's (from the
longest path of all the scene's stars).  Differences from the crop of a full
frame: rounding, and the far tails at more than 6 sigma from a star's path
(< 3e-9 of its flux per pixel), which the window leaves out beyond the star's
own box and the crop beyond the (common, larger) box of the full frame --
within 1e-6 of the peak, tested in tests/test_render_windows.py.

Negligible pairs are skipped: a pair whose total signal in the window is
bounded (Gaussian tail of the gap between the path and the window) below
``NEGLIGIBLE_E`` = 1e-3 e- is not drawn (against a read noise of tens of e-
per pixel; tested in tests/test_render_windows.py).

Noise: the full frame's detector chain (:func:`sim.detector.detector_chain`,
:mod:`sim.noise`) applied per window pixel, with the fixed patterns
(PRNU, DSNU, hot pixels) taken at the window's detector coordinates.  Shot
and read noise are independent per pixel, so a window equals the crop of a
full frame in distribution (tested in tests/test_noise.py); overlapping
windows get independent noise in their shared pixels (a crop would share it).  Cosmic rays are drawn for the
total window area and clipped to the window they start in.

Truth (``WindowStack.truth``): the stars whose spot box meets a window, as
rows of :data:`sim.frame.TRUTH_DTYPE`; computed on first access (it needs
each star's whole box for ``PEAK_SNR``), so a caller that only wants the
pixels does not pay for it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from ..core.errors import StarsmearError
from ._window_kernels import (
    draw_pairs,
    near_windows,
    origins_on_detector,
    window_pairs,
)
from .attitude import propagate
from .camera import camera_constants
from .detector import detector_chain
from .frame import empty_truth
from .noise import DetectorEffects
from .profiles import profile_table, table_reach_px
from .render import _truth, normalize_rng, on_detector_peak, star_rates
from .scene import Scene, scene_sensor
from .sensor import Sensor
from .smear import (
    _DIRECT_MAX_SUBSTEPS,
    NSIGMA,
    Paths,
    _direct_profiles,
    _row_weights,
    draw_paths,
    longest_path_px,
    smear_paths,
)

__all__ = ["WindowStack", "render_windows", "window_origins", "NEGLIGIBLE_E"]

log = logging.getLogger(__name__)

#: A (star, window) pair whose signal in the window is provably below this (electrons) is skipped.
NEGLIGIBLE_E = 1e-3


class WindowStack:
    """Rendered windows.

    pixels : (m, N, N) uint16 grey levels (float32 electrons when ideal), [k, y, x]
    origins_xy : (m, 2) int, detector pixel (x, y) of each window's [0, 0]
    index : (m,) int, which of the requested centres each window belongs to
    truth : structured array (sim.frame.TRUTH_DTYPE) of the stars touching a window
        (computed on first access)
    """

    __slots__ = ("pixels", "origins_xy", "index", "_truth")

    def __init__(self, pixels: np.ndarray, origins_xy: np.ndarray, index: np.ndarray, truth):
        self.pixels = pixels
        self.origins_xy = origins_xy
        self.index = index
        self._truth = truth  # an array, or a function that makes it

    @property
    def truth(self) -> np.ndarray:
        if callable(self._truth):
            self._truth = self._truth()
        return self._truth

    def __iter__(self):  # windows, origins, truth = render_windows(...)
        return iter((self.pixels, self.origins_xy, self.truth))


def window_origins(centres_xy, size_px: int, sensor: Sensor) -> tuple[np.ndarray, np.ndarray]:
    """Origins (m, 2) of the windows fully on the detector, and their indices."""
    c = np.ascontiguousarray(np.reshape(centres_xy, (-1, 2)), dtype=float)
    return origins_on_detector(c, int(size_px), sensor.width_px, sensor.height_px)


def render_windows(scene: Scene, sensor: Sensor, centres_xy, size_px: int, *, rng=None,
                   ideal: bool = False, integrated: bool = True,
                   effects: DetectorEffects | None = None,
                   max_skew: float = 0.02) -> WindowStack:
    """Render N x N windows around ``centres_xy`` (n, 2) pixel positions.

    Parameters as :func:`sim.render.render`; ``size_px`` is N.
    """
    if int(size_px) != size_px or size_px < 1:
        raise StarsmearError(f"window size must be a positive whole number, got {size_px!r}")
    N = int(size_px)
    sensor = scene_sensor(scene, sensor)
    gen, _ = normalize_rng(rng)
    effects = effects or DetectorEffects()
    org, index = window_origins(centres_xy, N, sensor)
    T = scene.exposure_s
    stack, truth = window_signal(scene, sensor, org, N, integrated=integrated)
    pixels = detector_chain(stack, sensor, exposure_s=T, rng=gen, effects=effects, ideal=ideal,
                            max_skew=max_skew, origins_xy=org)
    return WindowStack(pixels=pixels, origins_xy=org, index=index, truth=truth)


#: Cell size (px) of the coverage grid of :func:`sim._window_kernels.near_windows`.
_CELL_PX = 16


def window_signal(scene: Scene, sensor: Sensor, org: np.ndarray, N: int, *,
                  integrated: bool = True) -> tuple[np.ndarray, Callable[[], np.ndarray]]:
    """Expected star electrons (m, N, N) float64 in the windows at ``org``, and the truth.

    Candidates: the stars whose path (ends and middle, +- 6 sigma + 2 px)
    comes near a window.  Time nodes: the full frame's (:func:`sim.smear.smear_paths` of
    the longest 33-point path of *all* the scene's stars, :func:`sim.smear.longest_path_px`,
    so that a window is the crop of a full frame).
    The truth is returned as a function (evaluated by :class:`WindowStack` on
    first access).
    """
    org = np.ascontiguousarray(np.reshape(org, (-1, 2)), dtype=np.int64)
    m = len(org)
    stack = np.zeros((m, N, N))
    st = scene.stars
    if not len(st) or not m:
        return stack, empty_truth
    T = scene.exposure_s
    tr = sensor.row_readout_us * 1e-6
    R = (sensor.height_px - 1) / 2 * tr
    t_lo, t_hi = -T / 2 - R, T / 2 + R
    motion = scene.motion
    cam = camera_constants(sensor)
    sigma = sensor.psf_sigma_px
    Cs = propagate(scene.attitude, motion, np.array([t_lo, 0.0, t_hi]))
    cand = near_windows(np.ascontiguousarray(st.u_icrs.T, dtype=float), Cs, cam,
                        NSIGMA * sigma + 2.0, org, N, sensor.width_px, sensor.height_px,
                        _CELL_PX)
    if not len(cand):
        return stack, empty_truth
    u = st.u_icrs[cand]
    flux = star_rates(scene, sensor, cand) * T
    # the full frame's time quadrature, from the longest path as the full frame measures it
    # (33 points, all the scene's stars): the same scheme and nodes
    longest = longest_path_px(st.u_icrs, scene.attitude, motion, sensor, t_lo_s=t_lo,
                              t_hi_s=t_hi) or 0.0
    paths = smear_paths(u, scene.attitude, motion, sensor, exposure_s=T, longest_px=longest)
    # each star's own box, as in the full frame: +-6 sigma around its nodes
    xT, yT, box, wi, si, touch = window_pairs(
        np.ascontiguousarray(paths.x_px.T), np.ascontiguousarray(paths.y_px.T), flux, org, N,
        NSIGMA * sigma, 0.5 if integrated else 1.0, sigma, NEGLIGIBLE_E)

    def truth() -> np.ndarray:
        t = np.flatnonzero(touch)
        patches, px0, py0 = draw_paths(paths.select(t), flux[t], sigma, exposure_s=T,
                                       integrated=integrated, row_time_s=tr,
                                       cy_rows=sensor.cy_px)
        peak = on_detector_peak(patches, px0, py0, sensor)
        lit = peak > 0
        return _truth(scene, sensor, cand[t[lit]], u[t[lit]], flux[t[lit]], peak[lit])

    if len(wi):
        _draw(stack, xT, yT, box, flux, wi, si, org, paths, sigma=sigma, exposure_s=T,
              integrated=integrated, row_time_s=tr, cy_rows=sensor.cy_px)
    return stack, truth


def _draw(stack: np.ndarray, xT: np.ndarray, yT: np.ndarray, box: np.ndarray, flux: np.ndarray,
          wi: np.ndarray, si: np.ndarray, org: np.ndarray, paths: Paths, *, sigma: float,
          exposure_s: float, integrated: bool, row_time_s: float, cy_rows: float) -> None:
    """Add into the windows ``wi`` of ``stack`` the spots of their stars ``si`` in their ``box``.

    ``xT, yT`` (K, n): the stars' pixels at the nodes of ``paths`` (midpoint sub-steps, or
    Gauss-Legendre nodes about each star's reference instant).  Profiles from the float32
    tables of :func:`sim.profiles.profile_table`, or evaluated directly in float64 for
    paths of at most 4 nodes, as in the full frame (:func:`sim.smear.draw_paths`); the
    sums over the nodes are :func:`sim._window_kernels.draw_pairs`.
    """
    K = xT.shape[0]
    N = stack.shape[1]
    gauss = paths.w is not None
    if gauss:  # Gauss-Legendre nodes: their weights (and the rows' corrections) in the kernel
        scale = flux
        rw = np.empty((0, K, N))
    elif row_time_s > 0:
        scale = flux
        rw = _row_weights(org[:, 1, None] + np.arange(N), paths.t_s, paths.dt_s,
                          exposure_s=exposure_s, row_time_s=row_time_s, cy_rows=cy_rows)
    else:
        scale = flux * (paths.dt_s / exposure_s if exposure_s > 0 else 1.0 / K)
        rw = np.empty((0, K, N))
    if K <= _DIRECT_MAX_SUBSTEPS:
        gxd = _direct_profiles(xT[:, si].T - org[wi, 0, None], N, sigma, integrated)
        gyd = _direct_profiles(yT[:, si].T - org[wi, 1, None], N, sigma, integrated)
    else:
        gxd = gyd = np.empty((0, K, N))
    J = table_reach_px(sigma)
    val, slope = profile_table(sigma, J + N + 1, integrated=integrated)
    wk = np.ascontiguousarray(paths.w, dtype=np.float64) if gauss else np.empty(0)
    tref = (np.zeros(xT.shape[1]) if paths.t_ref_s is None
            else np.ascontiguousarray(paths.t_ref_s, dtype=np.float64)) if gauss else np.empty(0)
    inv_T = 1.0 / exposure_s if exposure_s > 0 else 0.0
    draw_pairs(stack, xT, yT, box, org, wi, si, scale, val, slope, J, gxd, gyd, rw, wk, tref,
               inv_T, float(row_time_s), float(cy_rows))
