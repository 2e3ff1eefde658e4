"""Benchmark of the extractors on one frame's worth of tracking windows.

~77 windows of 20 x 20 px at 3 deg/s, 86 ms (13 px streaks), faint-to-bright
stars; prints the median wall time per frame of every registered method, and
the closed-form vs quadrature cost of the eq-(4) template.  Not a test:

    /work/venv/bin/python experiments/bench_extract.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import numpy as np
from scipy.special import erf

from extract.context import FrameContext
from extract.registry import METHODS, get_method
from extract.template import complex_template, complex_template_quadrature
from sim.sensor import Sensor

log = logging.getLogger("bench_extract")


def _windows(sensor, n, N, blur, rng):
    """Independent of tests/: a quick streak generator (sub-stepped erf Gaussians)."""
    rng = np.random.default_rng(rng)
    g = sensor.adc_gain_e_per_dn
    bkg = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * 0.086
    t = (np.arange(200) + 0.5) / 200 - 0.5
    e = np.arange(N + 1) - 0.5
    out = np.empty((n, N, N), dtype=np.uint16)
    s = math.sqrt(2) * sensor.psf_sigma_px
    for i in range(n):
        c = (N - 1) / 2 + rng.uniform(-1, 1, 2)
        flux = 10 ** rng.uniform(3.7, 5)
        gx = 0.5 * np.diff(erf((e[None] - c[0] - blur[0] * t[:, None]) / s), axis=1)
        gy = 0.5 * np.diff(erf((e[None] - c[1] - blur[1] * t[:, None]) / s), axis=1)
        mu = bkg + flux * gy.T @ gx / len(t)
        el = rng.poisson(mu) + rng.normal(0, sensor.read_noise_e, mu.shape)
        out[i] = np.clip(np.floor(el / g), 0, sensor.max_dn)
    return out, rng.integers(0, 1000, (n, 2))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--windows", type=int, default=77)
    ap.add_argument("--window-px", type=int, default=20)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    sensor = Sensor()
    w = np.radians([1.0, 2.8, 0.0])
    ctx = FrameContext.from_rate(sensor, omega_rad_s=w, exposure_s=0.086)
    win, org = _windows(sensor, args.windows, args.window_px, ctx.blur_px, rng=0)
    log.info("%d windows of %d x %d px, streak %.1f px", args.windows, args.window_px,
             args.window_px, float(np.hypot(*ctx.blur_px)))
    med = {}
    for name in METHODS:
        m = get_method(name)
        m.extract(win, org, ctx)            # warm-up
        ts = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            m.extract(win, org, ctx)
            ts.append(time.perf_counter() - t0)
        med[name] = float(np.median(ts))
        log.info("%-12s median %8.3f ms / frame", name, med[name] * 1e3)
    if "simple" in med and "complex" in med:
        log.info("complex / simple = %.2f", med["complex"] / med["simple"])
    t0 = time.perf_counter()
    for _ in range(200):
        complex_template(sensor, ctx.blur_px, flux_e=2e4)
    tc = (time.perf_counter() - t0) / 200
    t0 = time.perf_counter()
    for _ in range(3):
        complex_template_quadrature(sensor, ctx.blur_px, flux_e=2e4)
    tq = (time.perf_counter() - t0) / 3
    log.info("eq (4) 7x7 template: closed form %.3f ms, quadrature %.2f ms (x%.0f)",
             tc * 1e3, tq * 1e3, tq / tc)


if __name__ == "__main__":
    main()
