"""Benchmark of the renderer: full 1024^2 frame and the tracking-window path (prints medians).

Run: ``python experiments/bench_render.py [--repeat 15]`` (one core: set OMP_NUM_THREADS=1).
Scene: RA 80, Dec 30 (Taurus/Auriga), 3 deg/s about x, 50 ms, all catalog stars, all noise on.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _median_ms(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def main() -> None:
    from sim.attitude import AngularMotion
    from sim.render import render
    from sim.scene import Scene
    from sim.sensor import Sensor
    from sim.windows import render_windows

    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--window-px", type=int, default=20)
    a = ap.parse_args()
    s = Sensor()
    sc = Scene.from_pointing(np.radians(80.0), np.radians(30.0), sensor=s, exposure_s=0.05,
                             motion=AngularMotion.constant(np.radians([3.0, 0.0, 0.0])))
    fr = render(sc, s, rng=0)
    g = fr.guide
    centres = np.c_[g["X"], g["Y"]]
    seeds = iter(range(10**6))
    full = _median_ms(lambda: render(sc, s, rng=next(seeds)), a.repeat)
    ideal = _median_ms(lambda: render(sc, s, ideal=True), a.repeat)
    win = _median_ms(lambda: render_windows(sc, s, centres, a.window_px, rng=next(seeds)),
                     a.repeat)
    print(f"stars in scene: {len(sc.stars)}, on detector: {len(fr.truth)}, guide: {len(g)}")
    print(f"full frame, all noise on: median {full:.1f} ms")
    print(f"full frame, ideal:        median {ideal:.1f} ms")
    print(f"{len(g)} windows of {a.window_px}^2 px: median {win:.2f} ms per frame")


if __name__ == "__main__":
    main()
