"""Attitude: RA/Dec/roll <-> rotation matrices, and body-rate propagation.

An attitude is the 3 x 3 rotation matrix ``C`` that takes a unit vector in
ICRS to the sensor frame, ``s = C @ u``.  Its rows are the sensor axes in
ICRS.  The sensor frame: +z is the boresight (towards the sky), +x along
increasing column, +y along increasing row.

At roll 0 image "up" (-y) points to celestial north and +x to celestial
west.  ``roll`` is a right-handed rotation of the sensor about its own +z:
the sensor axes become x' = cos(r) x + sin(r) y, y' = -sin(r) x + cos(r) y,
so the sky appears turned by -roll in the image.

A body rate omega (rad/s, about the sensor's own axes, relative to inertial
space) moves a star's direction in the sensor frame as ds/dt = -omega x s,
i.e. dC/dt = -[omega x] C.  Time ``t`` is measured from mid-exposure.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from ..core.errors import StarsmearError
from ..core.units import unit_to_radec

__all__ = [
    "AngularMotion",
    "attitude_from_radec_roll",
    "radec_roll_from_attitude",
    "quaternion_from_attitude",
    "propagate",
]


def attitude_from_radec_roll(ra_rad: float, dec_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """The attitude matrix (ICRS -> sensor) pointing the boresight at (ra, dec).

    Raises
    ------
    StarsmearError
        For a non-finite angle or |dec| > 90 deg.
    """
    for name, v in (("ra", ra_rad), ("dec", dec_rad), ("roll", roll_rad)):
        if not np.isfinite(v):
            raise StarsmearError(f"{name} must be a finite angle, got {v!r}")
    if abs(dec_rad) > np.pi / 2 + 1e-12:
        raise StarsmearError(f"dec must lie in [-90, 90] deg, got {np.degrees(dec_rad):g}")
    sa, ca = np.sin(ra_rad), np.cos(ra_rad)
    sd, cd = np.sin(dec_rad), np.cos(dec_rad)
    boresight = np.array([cd * ca, cd * sa, sd])
    if cd < 1e-12:  # at a pole "north" is undefined: take RA as the azimuth reference
        east = np.array([-sa, ca, 0.0])
        north = np.cross(boresight, east)
    else:
        east = np.array([-sa, ca, 0.0])
        north = np.array([-sd * ca, -sd * sa, cd])
    x0, y0 = -east, -north  # roll 0: +x west, +y south (image up = north)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    x = cr * x0 + sr * y0
    y = -sr * x0 + cr * y0
    return np.vstack([x, y, boresight])


def quaternion_from_attitude(C: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w), scalar last, of the rotation matrix ``C`` (s = C u): scipy's
    ``Rotation.from_matrix(C).as_quat()`` for an orthogonal matrix, its operations and bits
    (tests/test_dataset.py compares), in ~2 us instead of its ~27 us.

    Shepperd's choice of the largest of the diagonal and the trace, in Python floats."""
    m = np.asarray(C, dtype=float).tolist()
    tr = m[0][0] + m[1][1] + m[2][2]
    dec = (m[0][0], m[1][1], m[2][2], tr)
    ch = max(range(4), key=lambda i: (dec[i], -i))       # the first of equal ones
    q = [0.0, 0.0, 0.0, 0.0]                             # x, y, z, w
    if ch != 3:
        i = ch
        j, k = (i + 1) % 3, (i + 2) % 3
        q[i] = 1 - tr + 2 * m[i][i]
        q[j] = m[j][i] + m[i][j]
        q[k] = m[k][i] + m[i][k]
        q[3] = m[k][j] - m[j][k]
    else:
        q = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1], 1 + tr]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    x, y, z, w = (v / n for v in q)
    return x, y, z, w


def radec_roll_from_attitude(C: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`attitude_from_radec_roll`: (ra, dec, roll) in radians."""
    C = np.asarray(C, dtype=float)
    z = C[2]
    ra, dec = unit_to_radec(z)
    ra, dec = float(ra), float(dec)
    east = np.array([-np.sin(ra), np.cos(ra), 0.0])
    north = np.cross(z, east)
    # x = cos r (-east) + sin r (-north)
    roll = float(np.arctan2(-C[0] @ north, -C[0] @ east))
    return ra, dec, roll


@dataclass(frozen=True, kw_only=True)
class AngularMotion:
    """The body's angular motion about the sensor axes during an exposure.

    omega(t) = rate + accel * t + sum_i jitter_amp_i * 2 pi f_i cos(2 pi f_i t + phase_i)

    i.e. the jitter is a sinusoidal angular displacement of amplitude
    ``jitter_amp_rad`` (per axis) at ``jitter_freq_hz``.  ``t`` is seconds
    from the reference instant (mid-exposure of frame 0).

    Parameters
    ----------
    rate_rad_s : (3,) array
        Constant body rate (rad/s).
    accel_rad_s2 : (3,) array
        Constant angular acceleration (rad/s^2).
    jitter_amp_rad, jitter_freq_hz, jitter_phase_rad : (3,) arrays
        Per-axis sinusoidal jitter.
    """

    rate_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_rad_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    jitter_amp_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    jitter_freq_hz: np.ndarray = field(default_factory=lambda: np.zeros(3))
    jitter_phase_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("rate_rad_s", "accel_rad_s2", "jitter_amp_rad", "jitter_freq_hz",
                     "jitter_phase_rad"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (3,):
                raise StarsmearError(f"{name} needs three components (x, y, z)")
            if not np.all(np.isfinite(v)):
                raise StarsmearError(f"{name} must be finite, got {v.tolist()}")
            object.__setattr__(self, name, v)
        if np.any(self.jitter_freq_hz < 0):
            raise StarsmearError("jitter frequencies must not be negative")

    @classmethod
    def constant(cls, rate_rad_s) -> AngularMotion:
        return cls(rate_rad_s=np.asarray(rate_rad_s, dtype=float))

    @functools.cached_property
    def is_constant(self) -> bool:
        """No angular acceleration and no jitter (computed once: the fields are frozen)."""
        return not (np.any(self.accel_rad_s2) or np.any(self.jitter_amp_rad * self.jitter_freq_hz))

    def shifted(self, t0_s: float) -> AngularMotion:
        """The same motion with its time origin moved to ``t0_s``: omega'(t) = omega(t + t0)."""
        w = 2 * np.pi * self.jitter_freq_hz
        return AngularMotion(rate_rad_s=self.rate_rad_s + self.accel_rad_s2 * t0_s,
                             accel_rad_s2=self.accel_rad_s2, jitter_amp_rad=self.jitter_amp_rad,
                             jitter_freq_hz=self.jitter_freq_hz,
                             jitter_phase_rad=self.jitter_phase_rad + w * t0_s)

    def sweep_rad(self, half_t: float) -> float:
        """An upper bound of the angle turned between t = 0 and t = +-half_t."""
        w = 2 * np.pi * self.jitter_freq_hz
        return (np.linalg.norm(self.rate_rad_s) * half_t
                + 0.5 * np.linalg.norm(self.accel_rad_s2) * half_t ** 2
                + 2.0 * float(np.linalg.norm(self.jitter_amp_rad * np.minimum(1.0, w * half_t))))

    def omega(self, t) -> np.ndarray:
        """Body rate (..., 3) in rad/s at times t (s)."""
        t = np.asarray(t, dtype=float)[..., None]
        w = 2 * np.pi * self.jitter_freq_hz
        return (self.rate_rad_s + self.accel_rad_s2 * t
                + self.jitter_amp_rad * w * np.cos(w * t + self.jitter_phase_rad))


@njit(cache=True, fastmath=False, inline="always")
def rotated_row_major(C_ref, vx, vy, vz, out, i):
    """Compiled: ``out[i] = R(v) @ C_ref``, R(v) the rotation by the rotation vector v.

    Rodrigues' formula R = I + a [v x] + b [v x]^2 with a = sin(th) / th and
    b = (1 - cos th) / th^2 = 2 sin^2(th / 2) / th^2 (no cancellation), their
    Taylor series below th = 1e-4 (error < 1e-17).
    """
    th2 = vx * vx + vy * vy + vz * vz
    th = math.sqrt(th2)
    if th < 1e-4:
        a = 1.0 - th2 / 6.0 * (1.0 - th2 / 20.0)
        b = 0.5 - th2 / 24.0 * (1.0 - th2 / 30.0)
    else:
        a = math.sin(th) / th
        h = math.sin(0.5 * th) / th
        b = 2.0 * h * h
    # R = I + a K + b K^2 with K = [v x]; K^2 = v v^T - th^2 I
    R00 = 1.0 + b * (vx * vx - th2)
    R11 = 1.0 + b * (vy * vy - th2)
    R22 = 1.0 + b * (vz * vz - th2)
    R01, R10 = b * vx * vy - a * vz, b * vx * vy + a * vz
    R02, R20 = b * vx * vz + a * vy, b * vx * vz - a * vy
    R12, R21 = b * vy * vz - a * vx, b * vy * vz + a * vx
    for j in range(3):
        c0, c1, c2 = C_ref[0, j], C_ref[1, j], C_ref[2, j]
        out[i, 0, j] = R00 * c0 + R01 * c1 + R02 * c2
        out[i, 1, j] = R10 * c0 + R11 * c1 + R12 * c2
        out[i, 2, j] = R20 * c0 + R21 * c1 + R22 * c2


@njit(cache=True, fastmath=False)
def _rotated(C_ref, w, t, out):
    """Compiled: ``out[i] = R(-w t[i]) @ C_ref`` (:func:`rotated_row_major`)."""
    for i in range(t.shape[0]):
        rotated_row_major(C_ref, -w[0] * t[i], -w[1] * t[i], -w[2] * t[i], out, i)


@njit(cache=True, fastmath=False)
def _chain(C, R, out):
    """Compiled: ``out[0] = C``, ``out[i + 1] = R[i] @ out[i]``."""
    out[0] = C
    for i in range(R.shape[0]):
        for r in range(3):
            for j in range(3):
                out[i + 1, r, j] = (R[i, r, 0] * out[i, 0, j] + R[i, r, 1] * out[i, 1, j]
                                    + R[i, r, 2] * out[i, 2, j])


_BLOCK_STEPS = 1 << 16


def _steps(motion, edges_from: np.ndarray, h: np.ndarray, sign: float) -> np.ndarray:
    """Rotation matrices of midpoint steps of length ``h`` from ``edges_from`` (|t|) outwards."""
    mids = sign * (edges_from + 0.5 * h)
    rotvec = -motion.omega(mids) * (sign * h)[:, None]
    return Rotation.from_rotvec(rotvec).as_matrix()


def _integrated(C_ref: np.ndarray, motion, sign: float, tau: np.ndarray,
                max_step_s: float) -> np.ndarray:
    """Attitudes at times ``sign * tau`` (tau >= 0): the midpoint rule on the grid of steps
    h = max_step_s from t = 0, then one midpoint step (shorter than h) from the grid point
    below each time to it.  The grid does not depend on the other times asked for, so an
    attitude is the same in any batch (a sequence cut into tasks); it is built in blocks
    (memory independent of the span)."""
    h = float(max_step_s)
    j = np.floor(tau / h).astype(np.int64)
    n = int(j.max()) + 1
    order = np.argsort(j, kind="stable")
    base = np.empty((len(tau), 3, 3))
    C = np.ascontiguousarray(C_ref, dtype=float)
    pos = 0
    for start in range(0, n, _BLOCK_STEPS):
        if pos >= len(tau):
            break
        stop = min(n, start + _BLOCK_STEPS)
        R = _steps(motion, h * np.arange(start, stop), np.full(stop - start, h), sign)
        grid = np.empty((stop - start + 1, 3, 3))
        _chain(C, R, grid)
        end = pos + int(np.searchsorted(j[order[pos:]], stop))
        sel = order[pos:end]
        base[sel] = grid[j[sel] - start]
        C, pos = grid[-1].copy(), end
    rest = tau - j * h
    last = _steps(motion, j * h, rest, sign)
    return np.einsum("nij,njk->nik", last, base)


def propagate(C_ref: np.ndarray, motion: AngularMotion, t, *, max_step_s: float = 2e-4) -> np.ndarray:
    """Attitudes (..., 3, 3) at times ``t`` (s from the reference instant).

    Constant rate: the exact rotation ``C(t) = R(-omega t) C_ref`` (Rodrigues'
    formula, compiled; within 4e-16 of scipy's rotation-vector matrices).  Otherwise
    the body rate is integrated with the midpoint rule on steps of
    ``max_step_s`` (second-order; the error is far below 1e-6 px for the
    rates and accelerations of star trackers), vectorised: one uniform grid
    from t = 0 outwards, one last step to each time.  ``motion`` is anything
    with ``omega(t)`` and ``is_constant`` (an :class:`AngularMotion`, or a
    :class:`sim.motion.ProfileMotion`).
    """
    C_ref = np.asarray(C_ref, dtype=float)
    t = np.asarray(t, dtype=float)
    flat = t.reshape(-1)
    if motion.is_constant:
        out = np.empty((flat.size, 3, 3))
        _rotated(np.ascontiguousarray(C_ref), np.ascontiguousarray(motion.rate_rad_s),
                 np.ascontiguousarray(flat), out)
        return out.reshape(t.shape + (3, 3))
    out = np.empty((flat.size, 3, 3))
    for sign in (1.0, -1.0):  # outwards from t = 0 in both directions
        sel = np.flatnonzero(flat >= 0) if sign > 0 else np.flatnonzero(flat < 0)
        if sel.size:
            out[sel] = _integrated(C_ref, motion, sign, np.abs(flat[sel]), max_step_s)
    return out.reshape(t.shape + (3, 3))
