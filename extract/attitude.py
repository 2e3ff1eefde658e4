"""Attitude from star vectors: Wahba's problem solved by SVD (Markley 1988)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.units import RAD_TO_ARCSEC

__all__ = ["solve_wahba", "attitude_error_arcsec"]



def solve_wahba(body: np.ndarray, ref: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rotation C (ref -> body) minimising sum w_i |body_i - C ref_i|^2.

    Parameters
    ----------
    body : (n, 3) array
        Measured unit vectors in the sensor frame.
    ref : (n, 3) array
        Catalog unit vectors (ICRS).
    weights : (n,) array, optional

    Returns
    -------
    (3, 3) rotation matrix; needs n >= 2 non-parallel vectors.
    """
    body = np.asarray(body, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if len(body) < 2:
        raise ValueError("Wahba's problem needs at least two vectors")
    w = np.ones(len(body)) if weights is None else np.asarray(weights, dtype=float)
    B = (w[:, None] * body).T @ ref
    U, _, Vt = np.linalg.svd(B)
    d = _det3(U) * _det3(Vt)
    return (U * np.array([1.0, 1.0, d])) @ Vt


def _det3(a: np.ndarray) -> float:
    """The determinant of a 3 x 3 rotation or reflection (+-1: no pivoting needed)."""
    return float(a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
                 - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
                 + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))


def attitude_error_arcsec(C_est: np.ndarray, C_true: np.ndarray) -> tuple[float, float]:
    """(cross-boresight, roll) error of an attitude estimate, arcseconds.

    The error rotation C_est C_true^T is expressed in the sensor frame; its
    x, y components tilt the boresight, its z component is the roll error.
    """
    r = Rotation.from_matrix(C_est @ C_true.T).as_rotvec()
    return float(np.hypot(r[0], r[1]) * RAD_TO_ARCSEC), float(abs(r[2]) * RAD_TO_ARCSEC)
