"""Section ``render``: the renderer's own timings, whole frame and tracking windows.

Scene: RA 80, Dec 30 (Taurus/Auriga), 3 deg/s about x, 50 ms, all catalog stars, all noise
on.  Measured through the pipeline's stages on a
:class:`~starsmear.pipeline.frame.FrameData` of that scene:

* the whole frame: the ``render`` stage (:class:`~starsmear.pipeline.stages.RenderFrame`),
  all noise and ideal, against the 20 ms target;
* the windows: ``guide`` -> ``track`` (truth mode, fixed N) -> ``render_windows``, the
  last stage timed (it includes the windows' truth table, which scoring needs), against
  the 1 ms target, and beside it the same windows from the renderer alone (truth not built);
* the stages of each path (star spots, accumulation, expected charge, noise, ADC; numpy's
  own normal and Poisson generators on 1024^2 for reference), as shares of the total;
* the windows of the sweeps: frames of the Table 2 grid at its highest rate (3 deg/s,
  86 ms) from :func:`experiments.runner.frame_input`, through the first stages of
  :func:`experiments.runner.grid_pipeline` up to ``render_windows``, which is timed.

Run one core (``OMP_NUM_THREADS=1``) to compare with the targets.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ._common import BenchOptions, Table, frame_data, median_time

log = logging.getLogger(__name__)

__all__ = ["run_section", "FULL_FRAME_TARGET_MS", "WINDOWS_TARGET_MS"]

FULL_FRAME_TARGET_MS = 20.0
WINDOWS_TARGET_MS = 1.0

#: frames of the sweep grid whose window rendering is timed
RUNNER_FRAMES = 5


def _scene(sensor):
    from ._common import catalog_scene

    return catalog_scene(sensor, 0.0, 0.05, (np.radians(80.0), np.radians(30.0), 0.0),
                         rate_rad_s=np.radians([3.0, 0.0, 0.0]))


def _pct(v: float) -> str:
    return f"{v:.1%}"


def _stage_rows(stages: dict, repeats: int, total_s: float) -> tuple[tuple, ...]:
    rows = []
    for name, fn in stages.items():
        t = median_time(fn, repeats)
        rows.append((name, 1e3 * t, t / total_s))
    return tuple(rows)


def _frame_stages(scene, sensor, repeats, total_s):
    from ...sim.adc import quantize
    from ...sim.noise import DetectorEffects, expected_charge, shot_and_read, standard_normal
    from ...sim.render import star_signal
    from ...sim.smear import accumulate

    s = sensor
    sig = star_signal(scene, s)
    img = accumulate(sig.patches, sig.x0, sig.y0, width=s.width_px, height=s.height_px)
    eff = DetectorEffects()
    lam = expected_charge(img, s, exposure_s=scene.exposure_s, effects=eff)
    gen = np.random.default_rng(0)
    stages = {
        "star spots (paths, profiles, truth)": lambda: star_signal(scene, s),
        "accumulate boxes into the frame": lambda: accumulate(
            sig.patches, sig.x0, sig.y0, width=s.width_px, height=s.height_px),
        "expected charge": lambda: expected_charge(img, s, exposure_s=scene.exposure_s,
                                                   effects=eff),
        "shot + read noise": lambda: shot_and_read(lam, s, effects=eff, rng=gen),
        "ADC": lambda: quantize(lam, s),
        "  Box-Muller normals, 1024^2": lambda: standard_normal(gen, lam.shape),
        "  (numpy standard_normal float32, 1024^2)": lambda: gen.standard_normal(
            lam.shape, dtype=np.float32),
        "  (numpy poisson, 1024^2)": lambda: gen.poisson(lam),
    }
    return _stage_rows(stages, repeats, total_s)


def _window_stages(scene, sensor, org, N, repeats, total_s):
    from ...sim.adc import quantize
    from ...sim.noise import DetectorEffects, expected_charge, shot_and_read
    from ...sim.windows import window_signal

    s = sensor
    eff = DetectorEffects()
    stack, truth = window_signal(scene, s, org, N)
    lam = expected_charge(stack, s, exposure_s=scene.exposure_s, effects=eff, origins_xy=org)
    gen = np.random.default_rng(0)
    stages = {
        "star signal in the windows": lambda: window_signal(scene, s, org, N),
        "expected charge (fixed patterns)": lambda: expected_charge(
            stack, s, exposure_s=scene.exposure_s, effects=eff, origins_xy=org),
        "shot + read noise": lambda: shot_and_read(lam, s, effects=eff, rng=gen),
        "ADC": lambda: quantize(lam, s),
        "(truth table: on first access only)": truth,
    }
    return _stage_rows(stages, repeats, total_s)


def runner_windows(*, repeats: int, frames: int = RUNNER_FRAMES) -> dict:
    """The sweeps' window rendering: Table 2 grid at its highest rate, ``frames`` frames.

    Every frame is :func:`experiments.runner.frame_input` run through the stages of
    :func:`experiments.runner.grid_pipeline` before ``render_windows``; that stage is then
    timed (median of ``repeats`` per frame), and so is the renderer alone on the same
    windows (no truth table).  Returns the condition, the windows and the per-frame
    medians (s) of both.
    """
    from ...pipeline.stages import Pipeline, RenderWindows
    from ...sim.windows import render_windows
    from .. import runner
    from ..grid import load_grid

    grid = load_grid(Path(__file__).resolve().parents[1] / "table2.toml")
    cond = max(grid.conditions(), key=lambda c: c.rate_deg_s)
    sensor = grid.make_sensor()
    stages = runner.grid_pipeline(grid, sensor).stages
    cut = next(i for i, s in enumerate(stages) if isinstance(s, RenderWindows))
    before, stage = Pipeline(stages[:cut]), stages[cut]
    ts, bare, n, N = [], [], 0, 0
    for k in range(frames):
        data = before.run(runner.frame_input(grid, cond, k, sensor=sensor))
        n, N = len(data.plan.origins), data.plan.window_px
        ts.append(median_time(lambda data=data: stage.run(data), repeats))
        centres = data.plan.origins + (N - 1) / 2.0
        bare.append(median_time(lambda data=data, c=centres, N=N: render_windows(
            data.scene, sensor, c, N, rng=data.rng), repeats))
    return dict(condition=cond.key, n_windows=n, window_px=N, times_s=ts, bare_times_s=bare)


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    """The renderer's timings (see the module docstring); tables of medians."""
    from ...extract.tracking import TrackingConfig
    from ...pipeline import stages as st
    from ...sim.windows import render_windows

    repeats = opts.n_repeats(15, 5)
    N = int(opts.render_window_px)
    scene = _scene(sensor)
    render, ideal = st.RenderFrame(), st.RenderFrame(ideal=True)
    data = frame_data(sensor, scene, opts.seed)
    log.info("render: whole frame")
    full = median_time(lambda: render.run(data), repeats)  # each run draws on from data.rng
    t_ideal = median_time(lambda: ideal.run(data), repeats)
    frame = render.run(data).frame
    win_data = st.Pipeline([st.GuideSelection(),
                            st.Track(TrackingConfig(window_px=N), mode="truth")]).run(data)
    rw = st.RenderWindows()
    log.info("render: windows")
    t_win = median_time(lambda: rw.run(win_data), repeats)
    # the renderer alone, as before the pipeline (its lazy truth table never built)
    centres = win_data.plan.origins + (N - 1) / 2.0
    t_bare = median_time(lambda: render_windows(scene, sensor, centres, N, rng=data.rng),
                         repeats)
    n_guide, n_win = len(win_data.guide), len(win_data.plan.origins)
    head = Table(
        title="Render, stage by stage (RA 80°, Dec 30°, 3 °/s about x, 50 ms, all noise)",
        columns=("what", "median ms", "× target"),
        rows=(("whole frame, all noise (`render` stage)", 1e3 * full,
               1e3 * full / FULL_FRAME_TARGET_MS),
              ("whole frame, ideal (`render` stage, ideal=True)", 1e3 * t_ideal, None),
              (f"{n_win} windows of {N}² px (`guide` -> `track` truth -> `render_windows`)",
               1e3 * t_win, 1e3 * t_win / WINDOWS_TARGET_MS),
              ("the same windows, renderer only (`sim.windows.render_windows`, no truth table)",
               1e3 * t_bare, 1e3 * t_bare / WINDOWS_TARGET_MS)),
        formats=("", ".2f", ".2f"),
        notes=(f"Stars in the scene: {len(scene.stars)}, on the detector: {len(frame.truth)}, "
               f"guide stars: {n_guide} ({n_win} windows of {N}² px on the detector).  "
               f"Targets: whole frame ≤ {FULL_FRAME_TARGET_MS:g} ms, windows ≤ "
               f"{WINDOWS_TARGET_MS:g} ms per frame; medians of {repeats} runs.  The "
               "`render_windows` stage also builds the windows' truth (the scoring's), which "
               "the renderer alone leaves unbuilt.",),
    )
    log.info("render: stages")
    frame_rows = _frame_stages(scene, sensor, repeats, full)
    win_rows = _window_stages(scene, sensor, win_data.plan.origins, N, repeats, t_win)
    fmt = ("", ".2f", _pct)
    tables = [head,
              Table(title="Stages of the whole frame", columns=("stage", "median ms",
                                                                 "of the frame"),
                    rows=frame_rows, formats=fmt, align="lrr", level=3),
              Table(title=f"Stages of the {n_win} windows", columns=("stage", "median ms",
                                                                      "of the windows"),
                    rows=win_rows, formats=fmt, align="lrr", level=3)]
    log.info("render: the sweep runner's windows")
    rc = runner_windows(repeats=repeats, frames=2 if opts.quick else RUNNER_FRAMES)
    rows = []
    for label, key in (("`render_windows` stage of `grid_pipeline`", "times_s"),
                       ("renderer only, no truth table", "bare_times_s")):
        med = float(np.median(rc[key]))
        rows.append((f"{rc['n_windows']} windows of {rc['window_px']}² px ({label})", 1e3 * med,
                     1e3 * med / WINDOWS_TARGET_MS, " ".join(f"{1e3 * t:.2f}" for t in rc[key])))
    tables.append(Table(
        title=f"Windows of the sweeps (Table 2 grid, {rc['condition']})", level=3,
        columns=("what", "median ms / frame", "× target", "frames (ms)"),
        rows=tuple(rows),
        formats=("", ".2f", ".2f", ""), align="lrrl"))
    return tables
