"""Section ``crlb``: every method's rms error / Cramér-Rao bound, along and across the streak.

Per (rate, V) cell, ``n_stars`` synthetic stars of magnitude V on a jittered grid
(:meth:`sim.scene.Scene.from_pixels`: their mid-exposure positions are the given pixels)
go through the pipeline::

    FrameData(sensor, rng, scene)
      -> guide (every star of the scene: mag_range unbounded)
      -> track (mode="truth", an exact gyro: windows centred on the given pixel positions,
                sized by the tracking policy, the exact streak in the context)
      -> render_windows (all detector effects; the windows' truth is the renderer's)
      -> extract (every method of the registry)

and the errors of each method's centroids against the windows' truth are split along and
across the true streak and compared with :func:`extract.crlb.crlb_for_truth` (the Fisher
information of the exact pixelated smear model) of the same windows.
"""

from __future__ import annotations

import math

import numpy as np

from ._common import BenchOptions, Table, frame_data, omega

__all__ = ["run_section", "bench_crlb", "crlb_pipeline"]

EXPOSURE_S = 0.05


def crlb_pipeline(methods):
    """guide (all stars) -> track (truth, exact gyro) -> render_windows -> extract."""
    from ...extract.tracking import TrackingConfig
    from ...pipeline import stages as st

    return st.Pipeline([st.GuideSelection(mag_range=(-math.inf, math.inf)),
                        st.Track(TrackingConfig(gyro_noise_rad_s=0.0), mode="truth"),
                        st.RenderWindows(), st.Extract(methods)])


def _grid_xy(sensor, n_stars: int, rng) -> np.ndarray:
    side = int(math.ceil(math.sqrt(n_stars)))
    step = (sensor.width_px - 120) / side
    gx, gy = np.meshgrid(np.arange(side), np.arange(side))
    xy = 60 + step * np.stack([gx.ravel(), gy.ravel()], axis=1)[:n_stars]
    return xy + rng.uniform(-0.5, 0.5, xy.shape)


def bench_crlb(sensor, *, rates, vmags, n_stars: int, seed: int, methods=None) -> list[tuple]:
    """Rows ``(rate, V, method, found, rms along, rms across, CRLB along, CRLB across,
    along / CRLB, across / CRLB)``, lengths in px (rms over the windows)."""
    from ...extract.crlb import crlb_for_truth
    from ...extract.registry import METHODS
    from ...sim.attitude import AngularMotion
    from ...sim.scene import Scene

    pipe = crlb_pipeline(tuple(METHODS) if methods is None else tuple(methods))
    rng = np.random.default_rng(seed)
    out = []
    for rate in rates:
        w = omega(rate)
        for v in vmags:
            xy = _grid_xy(sensor, n_stars, rng)
            sc = Scene.from_pixels(xy[:, 0], xy[:, 1], sensor=sensor, exposure_s=EXPOSURE_S,
                                   vmag=np.full(len(xy), v), motion=AngularMotion.constant(w))
            data = pipe.run(frame_data(sensor, sc, rng))  # the same generator draws on
            win = data.windows
            tr = win.truth
            blur = np.stack([tr["X_END"] - tr["X_START"], tr["Y_END"] - tr["Y_START"]], axis=1)
            bound = crlb_for_truth(tr, win.origins, win.window_px, sensor=sensor,
                                   exposure_s=EXPOSURE_S)
            L = np.hypot(blur[:, 0], blur[:, 1])
            u = np.where(L[:, None] > 1e-6, blur / np.maximum(L, 1e-9)[:, None], [1.0, 0.0])
            cb_a = float(np.sqrt(np.mean(bound["sigma_along_px"] ** 2)))
            cb_c = float(np.sqrt(np.mean(bound["sigma_across_px"] ** 2)))
            for ex in data.extractions:
                det = ex.detections
                ok = det["ok"]
                e = np.stack([det["x"] - tr["X"], det["y"] - tr["Y"]], axis=1)[ok]
                ea = np.sum(e * u[ok], axis=1)
                ec = e[:, 1] * u[ok, 0] - e[:, 0] * u[ok, 1]
                ra = float(np.sqrt(np.mean(ea ** 2))) if ok.any() else float("nan")
                rc = float(np.sqrt(np.mean(ec ** 2))) if ok.any() else float("nan")
                out.append((rate, v, ex.method, float(ok.mean()), ra, rc, cb_a, cb_c,
                            ra / cb_a, rc / cb_c))
    return out


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    rates = (3.0,) if opts.quick else (1.0, 3.0, 5.0, 10.0)
    vmags = (3.0, 5.5) if opts.quick else (2.0, 3.0, 4.0, 5.0, 5.5, 6.0)
    n = 60 if opts.quick else 150
    rows = bench_crlb(sensor, rates=rates, vmags=vmags, n_stars=n, seed=opts.seed)
    return [Table(
        title=f"Error / Cramér-Rao bound ({n} stars per cell, 50 ms, windows rendered with all "
              "detector effects)",
        columns=("rate °/s", "V", "method", "found", "rms along px", "rms across px",
                 "CRLB along", "CRLB across", "along / CRLB", "across / CRLB"),
        rows=tuple(rows), formats=("g", "g", "", ".2f", ".4f", ".4f", ".4f", ".4f", ".2f", ".2f"),
        align="rrlrrrrrrr",
        notes=("Pipeline: guide (all stars) -> track (truth, exact gyro) -> render_windows -> "
               "extract; errors against the windows' rendered truth.",))]
