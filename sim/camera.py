"""Pinhole camera with principal point and Brown-Conrady distortion.

Forward: a direction s = (sx, sy, sz) in the sensor frame has normalised
coordinates (u, v) = (sx / sz, sy / sz); distortion maps them to (ud, vd)

    r^2 = u^2 + v^2,  g = 1 + k1 r^2 + k2 r^4 + k3 r^6
    ud  = u g + 2 p1 u v + p2 (r^2 + 2 u^2)
    vd  = v g + p1 (r^2 + 2 v^2) + 2 p2 u v

and the pixel is (x, y) = (cx + f ud, cy + f vd), f in pixels.  Pixel
coordinates follow the project convention: 0-based, centres at integers,
x = column, y = row.  The inverse solves the distortion by Newton's method
to machine precision.

The forward model is compiled (numba, ``cache=True``): :func:`pixel` for one
direction, used by :func:`project`, by :func:`project_rotated` (directions
seen through a series of attitudes, the smear paths) and by the kernels of
the tracking-window renderer, evaluates the formulas above in numpy's order
of operations, so the numbers are those of a numpy evaluation bit for bit.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from .sensor import Sensor

__all__ = ["project", "project_rotated", "unproject", "distort", "undistort", "camera_constants",
           "pixel", "rotated_pixels"]


@functools.lru_cache(maxsize=16)
def camera_constants(sensor: Sensor) -> tuple:
    """The constants of the compiled kernels below: (cx, cy, f, distorted, k1, k2, k3, p1, p2)."""
    return (float(sensor.cx_px), float(sensor.cy_px), float(sensor.focal_length_px),
            sensor.has_distortion, float(sensor.k1), float(sensor.k2), float(sensor.k3),
            float(sensor.p1), float(sensor.p2))


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _distort_point(u, v, k1, k2, k3, p1, p2):
    """The Brown-Conrady map of the module docstring at one point (in numpy's evaluation order)."""
    r2 = u * u + v * v
    g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    ud = u * g + 2 * p1 * u * v + p2 * (r2 + 2 * u * u)
    vd = v * g + p1 * (r2 + 2 * v * v) + 2 * p2 * u * v
    return ud, vd


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def pixel(sx, sy, sz, cam):
    """Compiled: pixel (x, y) of the direction (sx, sy, sz); NaN behind the camera (sz <= 0).

    ``cam`` is :func:`camera_constants`; the numbers are those of the module
    docstring in numpy's evaluation order (no fused multiply-adds), and the
    code has no branch on the data, so that loops over directions vectorise.
    """
    cx, cy, f, dist, k1, k2, k3, p1, p2 = cam
    u = sx / sz
    v = sy / sz
    if dist:
        u, v = _distort_point(u, v, k1, k2, k3, p1, p2)
    x = cx + f * u
    y = cy + f * v
    if not sz > 0:
        x = math.nan
        y = math.nan
    return x, y


@njit(cache=True, fastmath=False, error_model="numpy")
def rotated_pixels(uT, Cs, cam, xT, yT):
    """Compiled: pixels ``xT, yT`` (K, n) of the ICRS directions ``uT`` (3, n) at attitudes ``Cs``.

    ``xT[k, i], yT[k, i]`` is the :func:`pixel` of ``Cs[k] @ uT[:, i]`` (three
    dot products in order); the loop over the directions vectorises.
    """
    n = uT.shape[1]
    for k in range(Cs.shape[0]):
        c00, c01, c02 = Cs[k, 0, 0], Cs[k, 0, 1], Cs[k, 0, 2]
        c10, c11, c12 = Cs[k, 1, 0], Cs[k, 1, 1], Cs[k, 1, 2]
        c20, c21, c22 = Cs[k, 2, 0], Cs[k, 2, 1], Cs[k, 2, 2]
        for i in range(n):
            u0, u1, u2 = uT[0, i], uT[1, i], uT[2, i]
            sx = c00 * u0 + c01 * u1 + c02 * u2
            sy = c10 * u0 + c11 * u1 + c12 * u2
            sz = c20 * u0 + c21 * u1 + c22 * u2
            xT[k, i], yT[k, i] = pixel(sx, sy, sz, cam)


@njit(cache=True, fastmath=False, error_model="numpy")
def _distort_flat(u, v, k1, k2, k3, p1, p2, ud, vd):
    for i in range(u.shape[0]):
        ud[i], vd[i] = _distort_point(u[i], v[i], k1, k2, k3, p1, p2)


@njit(cache=True, fastmath=False, error_model="numpy")
def _project_flat(s, cam, x, y):
    for i in range(s.shape[0]):
        x[i], y[i] = pixel(s[i, 0], s[i, 1], s[i, 2], cam)


def distort(sensor: Sensor, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised coordinates from ideal ones."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    if not sensor.has_distortion:
        return u, v
    u, v = np.broadcast_arrays(u, v)
    ud, vd = np.empty(u.shape), np.empty(u.shape)
    _distort_flat(np.ravel(u), np.ravel(v), *camera_constants(sensor)[4:], ud.reshape(-1),
                  vd.reshape(-1))
    return ud[()], vd[()]


def undistort(sensor: Sensor, ud, vd, *, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Ideal normalised coordinates from distorted ones (Newton iterations)."""
    ud = np.asarray(ud, dtype=float)
    vd = np.asarray(vd, dtype=float)
    if not sensor.has_distortion:
        return ud, vd
    k1, k2, k3, p1, p2 = sensor.k1, sensor.k2, sensor.k3, sensor.p1, sensor.p2
    u, v = ud.copy(), vd.copy()
    for _ in range(iterations):
        r2 = u * u + v * v
        g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dg = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # dg/d(r^2)
        fu = u * g + 2 * p1 * u * v + p2 * (r2 + 2 * u * u) - ud
        fv = v * g + p1 * (r2 + 2 * v * v) + 2 * p2 * u * v - vd
        j11 = g + 2 * u * u * dg + 2 * p1 * v + 6 * p2 * u
        j12 = 2 * u * v * dg + 2 * p1 * u + 2 * p2 * v
        j21 = 2 * u * v * dg + 2 * p1 * u + 2 * p2 * v
        j22 = g + 2 * v * v * dg + 6 * p1 * v + 2 * p2 * u
        det = j11 * j22 - j12 * j21
        du = (j22 * fu - j12 * fv) / det
        dv = (-j21 * fu + j11 * fv) / det
        u -= du
        v -= dv
        if np.all(np.abs(du) + np.abs(dv) < 1e-16):
            break
    return u, v


def project(sensor: Sensor, s) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (x, y) of sensor-frame directions ``s`` (..., 3).

    Directions behind the camera (sz <= 0) give NaN.
    """
    s = np.asarray(s, dtype=float)
    x, y = np.empty(s.shape[:-1]), np.empty(s.shape[:-1])
    _project_flat(np.ascontiguousarray(s.reshape(-1, 3)), camera_constants(sensor), x.reshape(-1),
                  y.reshape(-1))
    return x[()], y[()]


def project_rotated(sensor: Sensor, u: np.ndarray, Cs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (n, K) of ICRS directions ``u`` (n, 3) at attitudes ``Cs`` (K, 3, 3).

    ``project(sensor, u @ Cs[k].T)`` for every k, in one pass
    (:func:`rotated_pixels`; the results are transposed views of (K, n) arrays).
    """
    uT = np.ascontiguousarray(np.reshape(u, (-1, 3)).T, dtype=float)
    Cs = np.ascontiguousarray(np.reshape(Cs, (-1, 3, 3)), dtype=float)
    xT, yT = np.empty((len(Cs), uT.shape[1])), np.empty((len(Cs), uT.shape[1]))
    rotated_pixels(uT, Cs, camera_constants(sensor), xT, yT)
    return xT.T, yT.T


def unproject(sensor: Sensor, x, y) -> np.ndarray:
    """Unit vectors (..., 3) in the sensor frame of pixel coordinates (x, y)."""
    f = sensor.focal_length_px
    ud = (np.asarray(x, dtype=float) - sensor.cx_px) / f
    vd = (np.asarray(y, dtype=float) - sensor.cy_px) / f
    u, v = undistort(sensor, ud, vd)
    s = np.stack([u, v, np.ones_like(u)], axis=-1)
    return s / np.linalg.norm(s, axis=-1, keepdims=True)
