"""The pixelated smeared-Gaussian streak model, shared by the ML fit and the Cramer-Rao bound.

A spot of unit flux whose centre moves uniformly by ``blur_px`` (end - start)
during the exposure, centred at mid-exposure on (cx, cy), integrated over
each pixel: the average of K pixel-integrated Gaussians along the segment
(midpoint rule with spacing ``substep_px``), separable in x and y so that
the image is a batch matrix product of 1-D profiles.  The profiles and their
derivatives are the one spot model, :func:`sim.psf.pixel_gaussian_rows`
(pinned to GalSim in tests/test_physics_models.py).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import StarsmearError
from ..sim.psf import pixel_gaussian_rows

__all__ = ["smeared_model"]


def _profiles(c: np.ndarray, off: np.ndarray, npx: int, s: float):
    """1-D pixel integrals and their derivative w.r.t. the centre (:mod:`sim.psf`).

    c : (n,) centres, off : (n, K) offsets along the streak; returns
    g, dg of shape (n, K, npx).
    """
    return pixel_gaussian_rows(c[:, None] + off, npx, s)


def smeared_model(cx, cy, blur_px, *, shape, sigma_px: float, substep_px: float = 0.5,
                  blur_derivatives: bool = False):
    """Unit-flux pixel-integrated smeared spot (n, Ny, Nx) and its d/dcx, d/dcy.

    With ``blur_derivatives`` also d/dbx, d/dby (the streak vector's
    components): sub-step j sits at c + b t_j, so d/db = t_j d/dc summed over
    the sub-steps.

    Parameters
    ----------
    cx, cy : (n,) arrays
        Mid-exposure centres (px, window coordinates).
    blur_px : (n, 2) array
        Streak vectors.
    shape : (Ny, Nx)
    """
    cx = np.atleast_1d(np.asarray(cx, dtype=float))
    cy = np.atleast_1d(np.asarray(cy, dtype=float))
    b = np.broadcast_to(np.asarray(blur_px, dtype=float).reshape(-1, 2), (len(cx), 2))
    if not sigma_px > 0 or not substep_px > 0:
        raise StarsmearError("sigma_px and substep_px must be positive")
    L = float(np.max(np.hypot(b[:, 0], b[:, 1]), initial=0.0))
    K = max(1, int(math.ceil(L / substep_px)))
    t = (np.arange(K) + 0.5) / K - 0.5
    gx, dgx = _profiles(cx, b[:, 0:1] * t[None, :], shape[1], sigma_px)
    gy, dgy = _profiles(cy, b[:, 1:2] * t[None, :], shape[0], sigma_px)
    gyT = np.swapaxes(gy, 1, 2)
    P = gyT @ gx / K
    Px = gyT @ dgx / K
    Py = np.swapaxes(dgy, 1, 2) @ gx / K
    if not blur_derivatives:
        return P, Px, Py
    Pbx = gyT @ (dgx * t[None, :, None]) / K
    Pby = np.swapaxes(dgy * t[None, :, None], 1, 2) @ gx / K
    return P, Px, Py, Pbx, Pby
