"""Benchmark of the renderer: full 1024^2 frame and the tracking-window path (prints medians).

Run: ``python experiments/bench_render.py [--repeat 15]`` (one core: set OMP_NUM_THREADS=1).
Scene: RA 80, Dec 30 (Taurus/Auriga), 3 deg/s about x, 50 ms, all catalog stars, all noise on.
Prints medians, their ratio to the targets (full frame <= 20 ms, windows <= 1 ms), and the
stages of a frame: star spots, accumulation, noise (with numpy's own normal and Poisson
generators on 1024^2 for reference); then the stages of the window path, and the windows of
the sweeps (``experiments.runner.simulate_frame``, Table 2 grid, 3 deg/s, 86 ms: its own
``render_windows`` calls, timed on the same arguments; ``--no-runner`` skips it).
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
    from starsmear.sim.adc import quantize
    from starsmear.sim.attitude import AngularMotion
    from starsmear.sim.noise import DetectorEffects, expected_charge, shot_and_read, standard_normal
    from starsmear.sim.render import render, star_signal
    from starsmear.sim.scene import Scene
    from starsmear.sim.sensor import Sensor
    from starsmear.sim.smear import accumulate
    from starsmear.sim.windows import render_windows

    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--window-px", type=int, default=20)
    ap.add_argument("--no-runner", action="store_true", help="skip the sweep-runner case")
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
    # stages of the full frame
    sig = star_signal(sc, s)
    img = accumulate(sig.patches, sig.x0, sig.y0, width=s.width_px, height=s.height_px)
    eff = DetectorEffects()
    lam = expected_charge(img, s, exposure_s=sc.exposure_s, effects=eff)
    gen = np.random.default_rng(0)
    stages = {
        "star spots (paths, profiles, truth)": lambda: star_signal(sc, s),
        "accumulate boxes into the frame": lambda: accumulate(
            sig.patches, sig.x0, sig.y0, width=s.width_px, height=s.height_px),
        "expected charge": lambda: expected_charge(img, s, exposure_s=sc.exposure_s,
                                                   effects=eff),
        "shot + read noise": lambda: shot_and_read(lam, s, effects=eff, rng=gen),
        "ADC": lambda: quantize(lam, s),
        "  Box-Muller normals, 1024^2": lambda: standard_normal(gen, lam.shape),
        "  (numpy standard_normal float32, 1024^2)": lambda: gen.standard_normal(
            lam.shape, dtype=np.float32),
        "  (numpy poisson, 1024^2)": lambda: gen.poisson(lam),
    }
    print(f"stars in scene: {len(sc.stars)}, on detector: {len(fr.truth)}, guide: {len(g)}")
    print(f"full frame, all noise on: median {full:.1f} ms ({full / 20.0:.2f} x the 20 ms target)")
    print(f"full frame, ideal:        median {ideal:.1f} ms")
    kept = len(render_windows(sc, s, centres, a.window_px, rng=0).index)
    print(f"{len(g)} windows of {a.window_px}^2 px ({kept} on the detector): median {win:.2f} ms "
          f"per frame "
          f"({win / 1.0:.2f} x the 1 ms target)")
    print("stages of the full frame (medians):")
    for name, fn in stages.items():
        ms = _median_ms(fn, a.repeat)
        print(f"  {name:44s} {ms:6.2f} ms ({ms / full:5.1%} of the frame)")
    _window_stages(sc, s, centres, a.window_px, a.repeat, win)
    if not a.no_runner:
        _runner_case(max(a.repeat, 15))


def _window_stages(sc, s, centres, N, repeat, total):
    from starsmear.sim.adc import quantize
    from starsmear.sim.noise import DetectorEffects, expected_charge, shot_and_read
    from starsmear.sim.windows import window_origins, window_signal

    org, _ = window_origins(centres, N, s)
    eff = DetectorEffects()
    stack, truth = window_signal(sc, s, org, N)
    lam = expected_charge(stack, s, exposure_s=sc.exposure_s, effects=eff, origins_xy=org)
    gen = np.random.default_rng(0)
    stages = {
        "star signal in the windows": lambda: window_signal(sc, s, org, N),
        "expected charge (fixed patterns)": lambda: expected_charge(
            stack, s, exposure_s=sc.exposure_s, effects=eff, origins_xy=org),
        "shot + read noise": lambda: shot_and_read(lam, s, effects=eff, rng=gen),
        "ADC": lambda: quantize(lam, s),
        "(truth table: on first access only)": truth,
    }
    print(f"stages of the {len(org)} windows (medians):")
    for name, fn in stages.items():
        ms = _median_ms(fn, repeat)
        print(f"  {name:44s} {ms:6.2f} ms ({ms / total:5.1%} of the windows)")


def _runner_case(repeat):
    """render_windows as experiments.runner.simulate_frame calls it (Table 2, 3 deg/s, 86 ms)."""
    from pathlib import Path

    import starsmear.sim.windows
    from starsmear.experiments import runner
    from starsmear.experiments.grid import load_grid

    grid = load_grid(Path(__file__).with_name("table2.toml"))
    cond = max(grid.conditions(), key=lambda c: c.rate_deg_s)
    calls = []
    real = starsmear.sim.windows.render_windows

    def spy(*args, **kw):
        calls.append(args)
        return real(*args, **kw)

    sensor = grid.make_sensor()
    starsmear.sim.windows.render_windows = spy
    try:
        for k in range(5):
            runner.simulate_frame(grid, cond, k, sensor=sensor)
    finally:
        starsmear.sim.windows.render_windows = real
    seeds = iter(range(10**6))
    ts = [_median_ms(lambda c=c: real(*c, rng=next(seeds)), repeat) for c in calls]
    n, N = len(calls[0][2]), calls[0][3]
    med = float(np.median(ts))
    print(f"sweep runner ({cond.key}): {n} windows of {N}^2 px, median {med:.2f} ms per frame "
          f"({med / 1.0:.2f} x the 1 ms target; frames {' '.join(f'{t:.2f}' for t in ts)})")

if __name__ == "__main__":
    main()
