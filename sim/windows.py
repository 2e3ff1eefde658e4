"""Fast path: render only N x N tracking windows, statistically identical to cropping a frame.

Windows are placed so that the centre (x, y) lies in the middle pixel (odd
N) or within half a pixel of the middle (even N):
``origin = floor(centre - (N - 1) / 2 + 1/2)``.  A window not fully on the
detector is **dropped** (every window has the same size; ``index`` says which
requested centres were kept).

Only the stars whose spot box meets a window are drawn (same spot model as
the full frame); the noise model is :mod:`sim.noise` applied per window
pixel, with the fixed patterns (PRNU, DSNU, hot pixels) taken at the
window's detector coordinates.  Shot and read noise are independent per
pixel, so a window equals the crop of a full frame in distribution; overlapping
windows get independent noise in their shared pixels (a crop would share
it).  Cosmic rays are drawn for the total window area and clipped to the
window they start in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sim.adc import quantize
from sim.errors import StarsmearError
from sim.noise import DetectorEffects, cosmic_charge, expected_charge, shot_and_read
from sim.render import normalize_rng, star_signal
from sim.scene import Scene
from sim.sensor import Sensor
from sim.smear import NSIGMA, positions

__all__ = ["WindowStack", "render_windows", "window_origins"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class WindowStack:
    """Rendered windows.

    pixels : (m, N, N) uint16 grey levels (float32 electrons when ideal), [k, y, x]
    origins_xy : (m, 2) int, detector pixel (x, y) of each window's [0, 0]
    index : (m,) int, which of the requested centres each window belongs to
    truth : structured array (sim.frame.TRUTH_DTYPE) of the stars touching a window
    """

    pixels: np.ndarray
    origins_xy: np.ndarray
    index: np.ndarray
    truth: np.ndarray

    def __iter__(self):  # windows, origins, truth = render_windows(...)
        return iter((self.pixels, self.origins_xy, self.truth))


def window_origins(centres_xy, size_px: int, sensor: Sensor) -> tuple[np.ndarray, np.ndarray]:
    """Origins (m, 2) of the windows fully on the detector, and their indices."""
    c = np.asarray(centres_xy, dtype=float).reshape(-1, 2)
    org = np.floor(c - (size_px - 1) / 2 + 0.5).astype(np.int64)
    ok = (np.all(np.isfinite(c), axis=1) & (org[:, 0] >= 0) & (org[:, 1] >= 0)
          & (org[:, 0] + size_px <= sensor.width_px) & (org[:, 1] + size_px <= sensor.height_px))
    return org[ok], np.flatnonzero(ok)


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
    gen, _ = normalize_rng(rng)
    effects = effects or DetectorEffects()
    org, index = window_origins(centres_xy, N, sensor)
    m = len(org)
    T = scene.exposure_s
    # candidate stars: trajectory ends and middle within reach of a window
    st = scene.stars
    reach = NSIGMA * sensor.psf_sigma_px + 2.0
    cand = np.zeros(0, dtype=int)
    if len(st) and m:
        tr = sensor.row_readout_us * 1e-6 * (sensor.height_px - 1) / 2
        xs, ys = positions(st.u_icrs, scene.attitude, scene.motion, sensor,
                           np.array([-T / 2 - tr, 0.0, T / 2 + tr]))
        with np.errstate(invalid="ignore"):
            lox, hix = np.nanmin(xs, 1) - reach, np.nanmax(xs, 1) + reach
            loy, hiy = np.nanmin(ys, 1) - reach, np.nanmax(ys, 1) + reach
            hit = ((lox[:, None] <= org[None, :, 0] + N - 0.5)
                   & (hix[:, None] >= org[None, :, 0] - 0.5)
                   & (loy[:, None] <= org[None, :, 1] + N - 0.5)
                   & (hiy[:, None] >= org[None, :, 1] - 0.5))
        cand = np.flatnonzero(hit.any(axis=1))
    sig = star_signal(scene, sensor, integrated=integrated, candidates=cand)
    ovl = _overlaps(sig, org, N) if len(sig.index) and m else None
    stack = _stamp(sig, org, N, ovl)
    if ideal:
        bg = ((sensor.background_e_per_px_per_s if effects.background else 0.0)
              + (sensor.dark_current_e_per_s if effects.dark_current else 0.0)) * T
        pixels = (stack + bg).astype(np.float32)
    else:
        lam = expected_charge(stack, sensor, exposure_s=T, effects=effects, origins_xy=org)
        e = shot_and_read(lam, sensor, effects=effects, rng=gen, max_skew=max_skew)
        if effects.cosmic_rays and m:
            cr = cosmic_charge(e.shape, sensor, exposure_s=T, rng=gen)
            if cr is not None:
                e += cr
        pixels = quantize(e, sensor, full_well=effects.full_well)
    # truth: the stars whose box meets a window
    touch = ovl.any(axis=1) if ovl is not None else np.zeros(len(sig.index), dtype=bool)
    return WindowStack(pixels=pixels, origins_xy=org, index=index, truth=sig.truth[touch])


def _overlaps(sig, org: np.ndarray, N: int) -> np.ndarray:
    """(n, m) bool: star box i meets window w."""
    n, ny, nx = sig.patches.shape
    return ((sig.x0[:, None] <= org[None, :, 0] + N - 1) & (sig.x0[:, None] + nx > org[None, :, 0])
            & (sig.y0[:, None] <= org[None, :, 1] + N - 1)
            & (sig.y0[:, None] + ny > org[None, :, 1]))


def _stamp(sig, org: np.ndarray, N: int, ovl: np.ndarray | None = None) -> np.ndarray:
    """Sum the star boxes into the (m, N, N) window stack (float64).

    One ``bincount`` over the box pixels of every overlapping (star, window)
    pair; pixels outside the window go to a dump bin that is cut off.
    """
    m = len(org)
    n, ny, nx = sig.patches.shape
    if n == 0 or m == 0:
        return np.zeros((m, N, N))
    if ovl is None:
        ovl = _overlaps(sig, org, N)
    si, wi = np.nonzero(ovl)
    dump = m * N * N
    lx = sig.x0[si, None] - org[wi, 0, None] + np.arange(nx)[None, :]  # (p, nx)
    ly = sig.y0[si, None] - org[wi, 1, None] + np.arange(ny)[None, :]  # (p, ny)
    ry = np.where((ly >= 0) & (ly < N), (wi[:, None] * N + ly) * N, dump)
    rx = np.where((lx >= 0) & (lx < N), lx, dump)
    flat = np.minimum(ry[:, :, None] + rx[:, None, :], dump)
    out = np.bincount(flat.reshape(-1), weights=sig.patches[si].reshape(-1),
                      minlength=dump + 1)
    return out[:dump].reshape(m, N, N)
