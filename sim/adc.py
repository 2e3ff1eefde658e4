"""Analogue-to-digital conversion, eq (3): grey = I / Q * 2^m, saturating at 2^m - 1."""

from __future__ import annotations

import numpy as np
from numba import njit

from .sensor import Sensor

__all__ = ["quantize", "adc_args", "dn_px"]


def quantize(charge_e: np.ndarray, sensor: Sensor, *, full_well: bool = True) -> np.ndarray:
    """Grey levels (uint16) of a charge image.

    ``dn = floor(min(e, Q) / g + bias)`` with gain g = Q / 2^m e-/DN (eq 3),
    clipped to [0, 2^m - 1].  The ADC truncates (floor), as a real ADC's
    transfer steps do; the mean offset of -1/2 DN is part of the bias.

    Parameters
    ----------
    charge_e : array (any shape)
        Electrons per pixel.
    sensor : Sensor
        ``full_well_e`` (Q), ``adc_bits`` (m), ``adc_bias_dn``.
    full_well : bool
        Clip the charge at the full well before conversion.
    """
    e = np.ascontiguousarray(charge_e, dtype=np.float32)
    dn = np.empty(e.shape, np.uint16)
    _convert(e.reshape(-1), *adc_args(sensor, full_well=full_well), dn.reshape(-1))
    return dn


@njit(cache=True, fastmath=False)
def _convert(e, scale, bias, biased, top, dn):
    """Compiled: dn = clip(floor(e scale (+ bias)), 0, top) in float32, as uint16."""
    for i in range(np.uint64(e.shape[0])):
        dn[i] = dn_px(e[i], scale, bias, biased, top)


@njit(inline="always")
def dn_px(e, scale, bias, biased, top):
    """One pixel of :func:`_convert`: uint16(clip(floor(e scale (+ bias)), 0, top)) (float32)."""
    v = e * scale
    if biased:
        v += bias
    return np.uint16(min(max(np.floor(v), np.float32(0.0)), top))


def adc_args(sensor: Sensor, *, full_well: bool = True) -> tuple:
    """(scale, bias, biased, top) of :func:`_convert` for ``sensor``."""
    scale = np.float32(1.0 / sensor.adc_gain_e_per_dn)
    bias = np.float32(sensor.adc_bias_dn)
    top = float(sensor.max_dn)
    if full_well:
        # floor(min(e, Q) g^-1 + b) = min(floor(e g^-1 + b), floor(Q g^-1 + b)): float32
        # multiplication, addition and floor are monotone, so clipping after is exact
        q = np.float32(sensor.full_well_e) * scale
        if sensor.adc_bias_dn:
            q += bias
        top = min(top, float(np.floor(q)))
    return scale, bias, bool(sensor.adc_bias_dn), np.float32(top)
