"""The physical frame renderer: stars -> electrons -> smeared spots -> noise -> ADC.

``render(scene, sensor, rng=...)`` returns a :class:`sim.frame.Frame`.  The
chain, in the order light travels (house style 5):

1. electrons per star, eq (2) (:mod:`sim.photometry`);
2. the smeared spot of every star along its true attitude path
   (:mod:`sim.smear`, pixel-integrated Gaussian sub-steps, eq 1 / 4 / 5);
3.-5. the detector chain, :func:`sim.detector.detector_chain` (shared with
   the window renderer): background and dark current, fixed patterns, shot
   and read noise, cosmic rays (:mod:`sim.noise`), ADC, eq (3) (:mod:`sim.adc`).

``ideal=True`` stops after step 2 plus the *uniform* expected background and
mean dark current (float32 electrons, no fixed patterns, no noise, no
quantisation).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..core.units import unit_to_radec
from .attitude import propagate
from .detector import detector_chain
from .frame import Frame, empty_truth
from .noise import DetectorEffects, pixel_variance
from .photometry import electron_rate
from .scene import Scene, scene_sensor
from .sensor import Sensor
from .smear import (
    accumulate,
    boxes,
    draw_paths,
    on_detector_max,
    path_lengths,
    positions,
    positions_about,
    positions_each,
    smear_paths,
)

__all__ = ["render", "StarSignal", "star_signal", "star_truth", "normalize_rng"]

log = logging.getLogger(__name__)


def normalize_rng(rng) -> tuple[np.random.Generator, int | None]:
    """``numpy.random.default_rng(rng)``, and the integer seed when one was given."""
    seed = int(rng) if isinstance(rng, int | np.integer) and not isinstance(rng, bool) else None
    return np.random.default_rng(rng), seed


@dataclass(frozen=True, eq=False)
class StarSignal:
    """Expected electrons of the stars that touch the detector, each in its own box.

    index : (n,) rows of ``scene.stars``
    patches : (n, ny, nx) electrons
    x0, y0 : (n,) first pixel of each box
    truth : structured array (n,)
    """

    index: np.ndarray
    patches: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    truth: np.ndarray


def _row_time_s(sensor: Sensor) -> float:
    return sensor.row_readout_us * 1e-6


def star_signal(scene: Scene, sensor: Sensor, *, integrated: bool = True,
                candidates: np.ndarray | None = None) -> StarSignal:
    """Draw the stars of ``scene`` (optionally only ``candidates``, indices into its stars)."""
    T = scene.exposure_s
    stars = scene.stars
    idx = np.arange(len(stars)) if candidates is None else np.asarray(candidates, dtype=int)
    rates = star_rates(scene, sensor, idx)
    u = stars.u_icrs[idx].reshape(-1, 3)
    tr = _row_time_s(sensor)
    paths = smear_paths(u, scene.attitude, scene.motion, sensor, exposure_s=T)
    finite = np.all(np.isfinite(paths.x_px) & np.isfinite(paths.y_px), axis=1)
    if not np.all(finite):
        paths = paths.select(finite)
        idx, rates, u = idx[finite], rates[finite], u[finite]
    flux = rates * T
    layout = None
    if len(idx):  # boxes wholly off the detector are not drawn: their peak is 0
        bx0, by0, nx, ny = boxes(paths, sensor.psf_sigma_px)
        on = ((bx0 + nx > 0) & (bx0 < sensor.width_px)
              & (by0 + ny > 0) & (by0 < sensor.height_px))
        if not np.all(on):
            paths = paths.select(on)
            idx, flux, u, bx0, by0 = idx[on], flux[on], u[on], bx0[on], by0[on]
        layout = (bx0, by0, nx, ny)  # every box keeps the size it has among all the stars
    patches, x0, y0 = draw_paths(paths, flux, sensor.psf_sigma_px, exposure_s=T,
                                 integrated=integrated, row_time_s=tr, cy_rows=sensor.cy_px,
                                 layout=layout)
    peak = on_detector_peak(patches, x0, y0, sensor)
    touch = peak > 0
    if np.all(touch):  # the usual case: no copy of the boxes
        truth = _truth(scene, sensor, idx, u, flux, peak)
        return StarSignal(index=idx, patches=patches, x0=x0, y0=y0, truth=truth)
    sel = np.flatnonzero(touch)
    truth = _truth(scene, sensor, idx[sel], u[sel], flux[sel], peak[sel])
    return StarSignal(index=idx[sel], patches=patches[sel], x0=x0[sel], y0=y0[sel], truth=truth)


def on_detector_peak(patches: np.ndarray, x0: np.ndarray, y0: np.ndarray,
                     sensor: Sensor) -> np.ndarray:
    """Brightest on-detector pixel (n,) of each box (0 for a box off the detector)."""
    return on_detector_max(patches, x0, y0, width=sensor.width_px, height=sensor.height_px)


def star_rates(scene: Scene, sensor: Sensor, idx: np.ndarray) -> np.ndarray:
    """Electron rates (e-/s) of the stars ``idx`` of ``scene``."""
    if scene.flux_e_per_s is not None:
        return np.asarray(scene.flux_e_per_s, dtype=float)[idx]
    if len(idx):
        stars = scene.stars
        return np.asarray(electron_rate(sensor, stars.vmag[idx], stars.teff_k[idx]), dtype=float)
    return np.zeros(0)


def star_truth(scene: Scene, sensor: Sensor, idx) -> np.ndarray:
    """Truth rows (:data:`sim.frame.TRUTH_DTYPE`) of the stars ``idx`` of ``scene``, without
    drawing them: the very positions, trajectory ends and flux of the rendered truth
    (with a rolling shutter, each star at its own row's mid-exposure); ``PEAK_SNR`` is NaN
    (it needs the drawn spot).  The scoring of tracking windows needs no more."""
    idx = np.asarray(idx, dtype=np.int64).reshape(-1)
    flux = star_rates(scene, sensor, idx) * scene.exposure_s
    return _truth(scene, sensor, idx, scene.stars.u_icrs[idx].reshape(-1, 3), flux, None)


def _truth(scene: Scene, sensor: Sensor, idx, u, flux, peak) -> np.ndarray:
    """Truth rows of the stars ``idx``; ``peak`` (their brightest expected pixel) gives
    ``PEAK_SNR``, None leaves it NaN."""
    n = len(idx)
    out = empty_truth(n)
    if n == 0:
        return out
    T = scene.exposure_s
    stars = scene.stars
    tr = _row_time_s(sensor)
    C, m = scene.attitude, scene.motion
    # mid-exposure time of each star: 0, or its row's mid time with a rolling shutter
    t_mid = np.zeros(n)
    if tr > 0:
        for _ in range(3):
            xs, ys = positions_each(u, C, m, sensor, t_mid)
            t_mid = (ys - sensor.cy_px) * tr
    q = np.linspace(-0.5, 0.5, 65) * T
    if tr > 0:  # every star at its own 65 instants, in one pass
        X, Y = positions_about(u, C, m, sensor, t_mid, q)
    else:
        X, Y = positions(u, C, m, sensor, q)
    ra, dec = unit_to_radec(stars.u_icrs[idx])
    out["HIP"] = stars.ids[idx]
    out["RA_DEG"] = np.degrees(ra)
    out["DEC_DEG"] = np.degrees(dec)
    out["VMAG"] = stars.vmag[idx]
    out["X"], out["Y"] = X[:, 32], Y[:, 32]
    out["X_START"], out["Y_START"] = X[:, 0], Y[:, 0]
    out["X_END"], out["Y_END"] = X[:, -1], Y[:, -1]
    out["FLUX_E"] = flux
    lo, hi = scene.guide_mag_range
    on = ((out["X"] >= -0.5) & (out["X"] < sensor.width_px - 0.5)
          & (out["Y"] >= -0.5) & (out["Y"] < sensor.height_px - 0.5))
    out["GUIDE"] = (on & (out["VMAG"] >= lo) & (out["VMAG"] <= hi)).astype(np.int16)
    if peak is None:
        out["PEAK_SNR"] = np.nan
    else:
        bg = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * T
        noise = np.sqrt(pixel_variance(peak, bg, read_noise_e=sensor.read_noise_e,
                                       adc_gain_e_per_dn=sensor.adc_gain_e_per_dn))
        out["PEAK_SNR"] = peak / noise
    out["LENGTH_PX"] = path_lengths(X, Y)
    out["ANGLE_DEG"] = np.degrees(np.arctan2(out["Y_END"] - out["Y_START"],
                                             out["X_END"] - out["X_START"]))
    return out


def _attitudes(scene: Scene):
    T = scene.exposure_s
    Cs = propagate(scene.attitude, scene.motion, np.array([-T / 2, 0.0, T / 2]))
    return Cs[0], scene.attitude, Cs[2]


def render(scene: Scene, sensor: Sensor | None = None, *, rng=None, ideal: bool = False,
           integrated: bool = True, effects: DetectorEffects | None = None,
           max_skew: float = 0.02) -> Frame:
    """Render one frame.

    Parameters
    ----------
    scene : Scene
    sensor : Sensor, optional
        Default: the scene's own (:func:`sim.scene.scene_sensor`; a different one is refused).
    rng : numpy.random.Generator, int or None
        Randomness of the noise (fixed patterns come from ``sensor.fpn_seed``).
    ideal : bool
        float32 expected electrons (stars + uniform background + mean dark),
        no noise, no quantisation.
    integrated : bool
        Pixel-integrated spots (default) or point-sampled (eq 1 literally).
    effects : DetectorEffects, optional
        Switch individual detector effects off.
    max_skew : float
        Criterion of the normal approximation of shot + read noise
        (:func:`sim.noise.shot_and_read`).

    Returns
    -------
    Frame
    """
    sensor = scene_sensor(scene, sensor)
    gen, seed = normalize_rng(rng)
    effects = effects or DetectorEffects()
    sig = star_signal(scene, sensor, integrated=integrated)
    W, H = sensor.width_px, sensor.height_px
    img = accumulate(sig.patches, sig.x0, sig.y0, width=W, height=H)
    T = scene.exposure_s
    pixels = detector_chain(img, sensor, exposure_s=T, rng=gen, effects=effects, ideal=ideal,
                            max_skew=max_skew)
    C0, C1, C2 = _attitudes(scene)
    log.debug("rendered %d stars", len(sig.truth))
    return Frame(pixels=pixels, truth=sig.truth, attitude_start=C0, attitude_mid=C1,
                 attitude_end=C2, sensor=sensor, epoch=scene.epoch, exposure_s=T,
                 motion=scene.motion, seed=seed, ideal=ideal)

