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
"""

from __future__ import annotations

import numpy as np

from sim.sensor import Sensor

__all__ = ["project", "unproject", "distort", "undistort"]


def distort(sensor: Sensor, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised coordinates from ideal ones."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    if not sensor.has_distortion:
        return u, v
    r2 = u * u + v * v
    g = 1.0 + r2 * (sensor.k1 + r2 * (sensor.k2 + r2 * sensor.k3))
    ud = u * g + 2 * sensor.p1 * u * v + sensor.p2 * (r2 + 2 * u * u)
    vd = v * g + sensor.p1 * (r2 + 2 * v * v) + 2 * sensor.p2 * u * v
    return ud, vd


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
    sz = s[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(sz > 0, s[..., 0] / sz, np.nan)
        v = np.where(sz > 0, s[..., 1] / sz, np.nan)
    ud, vd = distort(sensor, u, v)
    f = sensor.focal_length_px
    return sensor.cx_px + f * ud, sensor.cy_px + f * vd


def unproject(sensor: Sensor, x, y) -> np.ndarray:
    """Unit vectors (..., 3) in the sensor frame of pixel coordinates (x, y)."""
    f = sensor.focal_length_px
    ud = (np.asarray(x, dtype=float) - sensor.cx_px) / f
    vd = (np.asarray(y, dtype=float) - sensor.cy_px) / f
    u, v = undistort(sensor, ud, vd)
    s = np.stack([u, v, np.ones_like(u)], axis=-1)
    return s / np.linalg.norm(s, axis=-1, keepdims=True)
