"""Section ``peers``: our whole-frame render against a naive numpy renderer and GalSim.

A full 1024^2 frame (3 deg/s, 50 ms, all noise) rendered by the pipeline's ``render``
stage (:class:`~starsmear.pipeline.stages.RenderFrame`) vs

* a naive numpy renderer of the same stars (per star: eq (1) sub-stepped along the true
  trail, evaluated separably on the full grid, then plain ``Generator.poisson`` + read
  noise + ADC), and
* GalSim drawing the same stars static (pixel-integrated Gaussians, Poisson noise).

The peers draw the stars of the frame's own truth.  GalSim is a bench-only dependency,
imported here.  The peers are slow (seconds to tens of seconds a frame), so they run
``repeats // 3`` times (at least once) after their warm-up.
"""

from __future__ import annotations

import math

import numpy as np

from ._common import (
    BenchOptions,
    Table,
    catalog_scene,
    frame_data,
    median_time,
    ms,
)

__all__ = ["run_section", "naive_render", "galsim_render", "bench_peers"]


def naive_render(truth, sensor, exposure_s, rng):
    """Per star: eq (1) point-sampled at K sub-steps of its straight trail, full grid."""
    H, W = sensor.height_px, sensor.width_px
    s = sensor.psf_sigma_px
    xs, ys = np.arange(W, dtype=float), np.arange(H, dtype=float)
    img = np.zeros((H, W))
    for r in truth:
        L = math.hypot(r["X_END"] - r["X_START"], r["Y_END"] - r["Y_START"])
        K = max(1, int(math.ceil(4 * L / s)))
        t = (np.arange(K) + 0.5) / K
        cx = r["X_START"] + (r["X_END"] - r["X_START"]) * t
        cy = r["Y_START"] + (r["Y_END"] - r["Y_START"]) * t
        gx = np.exp(-0.5 * ((xs[None, :] - cx[:, None]) / s) ** 2)
        gy = np.exp(-0.5 * ((ys[None, :] - cy[:, None]) / s) ** 2)
        img += (r["FLUX_E"] / (2 * math.pi * s * s * K)) * (gy.T @ gx)
    lam = img + (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * exposure_s
    e = rng.poisson(lam) + rng.normal(0.0, sensor.read_noise_e, lam.shape)
    return np.clip(np.floor(e / sensor.adc_gain_e_per_dn), 0, sensor.max_dn).astype(np.uint16)


def galsim_render(truth, sensor, exposure_s, seed):
    """GalSim: the stars of ``truth`` static, pixel-integrated Gaussians + PoissonNoise."""
    import galsim

    img = galsim.ImageF(sensor.width_px, sensor.height_px, scale=1.0)
    for r in truth:
        galsim.Gaussian(sigma=sensor.psf_sigma_px, flux=float(r["FLUX_E"])).drawImage(
            image=img, center=galsim.PositionD(r["X"] + 1.0, r["Y"] + 1.0), add_to_image=True)
    bg = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * exposure_s
    img.addNoise(galsim.PoissonNoise(galsim.BaseDeviate(seed), sky_level=bg))
    return img.array


def bench_peers(sensor, *, repeats: int, seed: int) -> list[tuple]:
    """Rows ``(label, median s, × ours)``."""
    from ...pipeline.stages import RenderFrame

    T = 0.05
    render = RenderFrame()
    moving = frame_data(sensor, catalog_scene(sensor, 3.0, T), seed)
    static = frame_data(sensor, catalog_scene(sensor, 0.0, T), seed)
    fr = render.run(moving).frame
    fr0 = render.run(static).frame
    rng = np.random.default_rng(seed)
    t_ours = median_time(lambda: render.run(moving), repeats)
    t_ours0 = median_time(lambda: render.run(static), repeats)
    slow = max(1, repeats // 3)
    t_naive = median_time(lambda: naive_render(fr.truth, sensor, T, rng), slow)
    t_gs = median_time(lambda: galsim_render(fr0.truth, sensor, T, seed), slow)
    return [
        (f"ours, smeared 3 °/s 50 ms, all noise ({len(fr.truth)} stars)", t_ours, 1.0),
        ("naive numpy, same stars smeared (eq 1 per star on the full grid + Generator.poisson)",
         t_naive, t_naive / t_ours),
        (f"ours, static ({len(fr0.truth)} stars)", t_ours0, t_ours0 / t_ours),
        ("GalSim, same stars static (pixel-integrated Gaussians + PoissonNoise)", t_gs,
         t_gs / t_ours),
    ]


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    rows = bench_peers(sensor, repeats=opts.n_repeats(), seed=opts.seed)
    return [Table(title="Render, 1024 x 1024, against peers", columns=("renderer", "median ms",
                                                                       "× ours"),
                  rows=tuple(rows), formats=("", ms, ".2f"), align="lrr")]
