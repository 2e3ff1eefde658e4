"""Section ``extract``: every registered method on one frame's tracking windows.

The frame is composed from the pipeline's stages, as the sweeps compose theirs::

    FrameData(sensor, rng=seed, scene)            # 3 deg/s, 86 ms, catalog stars
      -> guide (the n_windows brightest guide stars on the detector)
      -> track (mode="truth": windows centred on the true mid-exposure positions,
                sized by the tracking policy; the gyro's streak in the context)
      -> render (the whole frame) -> cut_windows
      -> extract (every method of the registry on the same windows, timed)
      -> score

Timing: the ``extract`` stage's own :attr:`Extraction.time_s` (the extraction alone, as
the paper and the sweeps' ``time_s``), the stage run ``repeats`` times after a warm-up,
the methods interleaved; the median per method is reported.  The last run is scored
(:class:`~starsmear.pipeline.stages.Score`), so the table also says what each method found.
"""

from __future__ import annotations

import numpy as np

from ._common import BenchOptions, Table, catalog_scene, frame_data, ms

__all__ = ["run_section", "bench_extraction", "EXPOSURE_S", "RATE_DEG_S"]

EXPOSURE_S = 0.086  # the paper's group-1 exposure: 13 px streaks at 3 deg/s
RATE_DEG_S = 3.0


def extraction_frame(sensor, *, seed: int, n_windows: int = 77):
    """The frame's data up to its windows: guide -> track (truth) -> render -> cut_windows."""
    from ...pipeline import stages as st

    pipe = st.Pipeline([st.GuideSelection(max_tracked=n_windows), st.Track(mode="truth"),
                        st.RenderFrame(), st.CutWindows()])
    return pipe.run(frame_data(sensor, catalog_scene(sensor, RATE_DEG_S, EXPOSURE_S), seed))


def bench_extraction(sensor, *, repeats: int, seed: int, n_windows: int = 77,
                     methods=None) -> tuple[list[tuple], object]:
    """Every method on the tracking windows of one rendered frame (the issue's "typical
    field": ~77 guide stars), 3 deg/s, 86 ms.

    Returns rows ``(method, median s per frame, × simple, correct rate)`` and the frame's
    :class:`~starsmear.pipeline.frame.FrameData` (its windows, extractions and scores).
    """
    from ...extract.registry import METHODS
    from ...pipeline import stages as st

    data = extraction_frame(sensor, seed=seed, n_windows=n_windows)
    extract = st.Extract(tuple(METHODS) if methods is None else tuple(methods))
    times: dict[str, list[float]] = {}
    out = extract.run(data)  # warm-up (compiled kernels, caches)
    for _ in range(repeats):
        out = extract.run(data)
        for e in out.extractions:
            times.setdefault(e.method, []).append(e.time_s)
    out = st.Score().run(out)
    med = {m: float(np.median(t)) for m, t in times.items()}
    base = med.get("simple", next(iter(med.values())))
    rows = [(s.method, med[s.method], med[s.method] / base, s.correct_rate) for s in out.scores]
    return rows, out


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    rows, data = bench_extraction(sensor, repeats=opts.n_repeats(), seed=opts.seed)
    w = data.windows
    n = len(w)
    return [Table(
        title=f"Extraction per frame ({n} windows of {w.window_px} x {w.window_px} px, "
              f"{RATE_DEG_S:g} °/s, {EXPOSURE_S * 1e3:g} ms)",
        columns=("method", "median ms / frame", "µs / window", "× simple", "correct"),
        rows=tuple((m, t, t, r, c) for m, t, r, c in rows),
        formats=("", ms, lambda t: f"{1e6 * t / max(n, 1):.1f}", ".2f", ".2f"), align="lrrrr",
        notes=(f"Pipeline: {' -> '.join(('guide', 'track (truth)', 'render', 'cut_windows', 'extract', 'score'))}; "
               f"the `extract` stage's own timing (`Extraction.time_s`), median of "
               f"{opts.n_repeats()} runs; correct = centroid within 2 px of the rendered truth, "
               f"per guide star.",))]
