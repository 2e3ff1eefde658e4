"""The detector chain: expected star electrons -> charge -> noise -> cosmic rays -> ADC.

One function, :func:`detector_chain`, used by the full-frame renderer
(:func:`sim.render.render`) and by the tracking-window renderer
(:func:`sim.windows.render_windows`), in the order light travels (house
style 5):

1. expected charge lambda = (S + B T) G + D T, fixed patterns G, D taken at
   each block's detector coordinates (:func:`sim.noise.expected_charge`);
2. Poisson shot noise and Gaussian read noise (:func:`sim.noise.shot_and_read`);
3. cosmic-ray charge (:func:`sim.noise.cosmic_charge`);
4. ADC, eq (3) (:func:`sim.adc.quantize`).

``ideal=True`` replaces all of it by the star electrons plus the *uniform*
expected background and mean dark current, as float32 (no fixed patterns, no
noise, no quantisation, no random numbers drawn).
"""

from __future__ import annotations

import numpy as np

from .adc import adc_args, quantize
from .noise import (
    DetectorEffects,
    charge_noise_adc,
    cosmic_charge,
    exact_poisson_range,
    expected_charge,
    shot_and_read,
    standard_normal,
)
from .sensor import Sensor

__all__ = ["detector_chain"]


def detector_chain(signal_e: np.ndarray, sensor: Sensor, *, exposure_s: float,
                   rng: np.random.Generator, effects: DetectorEffects, ideal: bool = False,
                   max_skew: float = 0.02, origins_xy=None) -> np.ndarray:
    """Pixels of a frame or of a stack of windows from their expected star electrons.

    Parameters
    ----------
    signal_e : array
        Expected star electrons of the exposure, (H, W) for a full frame or
        (m, N, N) for windows (float64).
    sensor : Sensor
    exposure_s : float
        Exposure T (s).
    rng : numpy.random.Generator
        Consumed in a fixed order: shot + read noise, then cosmic rays (none
        drawn when ``ideal`` or when there are no pixels).
    effects : DetectorEffects
    ideal : bool
        float32 expected electrons (stars + uniform background + mean dark).
    max_skew : float
        Criterion of the normal approximation (:func:`sim.noise.shot_and_read`).
    origins_xy : (m, 2) int array, optional
        For a stack of windows: detector pixel (x, y) of each window's [0, 0],
        where the fixed patterns are taken.

    Returns
    -------
    array of the shape of ``signal_e``
        uint16 grey levels, or float32 electrons when ``ideal``.
    """
    T = exposure_s
    if ideal:
        bg = ((sensor.background_e_per_px_per_s if effects.background else 0.0)
              + (sensor.dark_current_e_per_s if effects.dark_current else 0.0)) * T
        return (signal_e + bg).astype(np.float32)
    sr = sensor.read_noise_e if effects.read_noise else 0.0
    lo, hi = exact_poisson_range(float(sr), max_skew)
    if effects.shot_noise and sr > 0 and not hi > lo and not (
            effects.cosmic_rays and sensor.cosmic_rate_per_cm2_s > 0):
        # every pixel on the normal path and no cosmic rays: the same steps in one pass
        z = standard_normal(rng, np.shape(signal_e))
        return charge_noise_adc(signal_e, sensor, exposure_s=T, effects=effects, z=z,
                                read_noise_e=sr, adc=adc_args(sensor, full_well=effects.full_well),
                                origins_xy=origins_xy)
    lam = expected_charge(signal_e, sensor, exposure_s=T, effects=effects, origins_xy=origins_xy)
    e = shot_and_read(lam, sensor, effects=effects, rng=rng, max_skew=max_skew)
    if effects.cosmic_rays and e.size:
        cr = cosmic_charge(e.shape, sensor, exposure_s=T, rng=rng)
        if cr is not None:
            e += cr
    return quantize(e, sensor, full_well=effects.full_well)
