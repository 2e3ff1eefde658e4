"""Section ``fullframe``: full-frame detection with no prior (:mod:`extract.fullframe`) vs SEP.

Frames: the pipeline's ``render`` stage (:class:`~starsmear.pipeline.stages.RenderFrame`)
on a :class:`~starsmear.pipeline.frame.FrameData` of the catalog scene at 3, 5 and 10
deg/s (50 ms), seed ``seed + k`` for frame k.  On every frame ours and SEP (Background +
extract at 1.5 sigma) are timed alternately, and so is ours on a first call at a new rate
(its filter tables cleared before every call).  Detections are matched to the frame's own
truth (:func:`extract.matching.match_truth`, 2 px).  SEP is a bench-only dependency,
imported here.
"""

from __future__ import annotations

import numpy as np

from ._common import (
    BenchOptions,
    Table,
    catalog_scene,
    frame_data,
    median_time,
    ms,
    omega,
)

__all__ = ["run_section", "bench_fullframe", "MAG_BINS"]

MAG_BINS = ((-2.0, 4.0), (4.0, 5.0), (5.0, 5.5), (5.5, 6.0), (6.0, 6.38))
EXPOSURE_S = 0.05


def bench_fullframe(sensor, *, frames: int, repeats: int, seed: int,
                    rates=(3.0, 5.0, 10.0)) -> tuple[list[tuple], list[tuple]]:
    """Ours vs SEP on the same frames; also ours on a first call at a new rate.

    Returns the timing/recall rows ``(rate, detector, median s, × ours, guide recall,
    false per frame, rms centroid error px)`` and, per rate, detector and magnitude bin,
    the recall of the guide stars in that bin ``(rate, name, lo, hi, found, n)``.

    ``detect_streaks`` caches its filter tables per streak vector; the
    "cold" row clears that cache before every call (what each frame costs
    when the rate changes by more than 1/32 px of streak between frames).
    """
    import sep

    from ...extract import fullframe
    from ...extract.context import FrameContext
    from ...extract.fullframe import detect_streaks
    from ...extract.matching import match_truth
    from ...pipeline.stages import RenderFrame

    T = EXPOSURE_S
    render = RenderFrame()
    out, by_mag = [], []
    for rate in rates:
        mag = {name: np.zeros((len(MAG_BINS), 2)) for name in ("ours", "sep")}
        sc = catalog_scene(sensor, rate, T)
        ctx = FrameContext.from_rate(sensor, omega_rad_s=omega(rate), exposure_s=T)
        acc = {name: [[], [], [], [], []] for name in ("ours", "sep", "cold")}
        for k in range(frames):
            fr = render.run(frame_data(sensor, sc, seed + k)).frame
            img = fr.pixels

            def run_sep(img=img):
                d = img.astype(np.float32)
                bk = sep.Background(d)
                return sep.extract(d - bk, 1.5, err=bk.globalrms)

            def run_cold(img=img, ctx=ctx):
                fullframe._filters.cache_clear()
                return detect_streaks(img, ctx)

            for name, fn in (("ours", lambda img=img, ctx=ctx: detect_streaks(img, ctx)),
                             ("sep", run_sep), ("cold", run_cold)):
                t = median_time(fn, repeats)
                det = fn()
                m = match_truth(det["x"], det["y"], fr.truth, radius_px=2.0)
                a = acc[name]
                a[0].append(t)
                a[1].append(m.n_found)
                a[2].append(m.n_guide)
                a[3].append(m.n_false)
                a[4].extend(m.error_px)
                if name in mag:
                    for b, (lo, hi) in enumerate(MAG_BINS):
                        sub = fr.truth[(fr.truth["GUIDE"] == 1) & (fr.truth["VMAG"] > lo)
                                       & (fr.truth["VMAG"] <= hi)]
                        mb = match_truth(det["x"], det["y"], sub, radius_px=2.0)
                        mag[name][b] += (mb.n_found, mb.n_guide)
        for name, counts in mag.items():
            by_mag += [(rate, name, lo, hi, int(c[0]), int(c[1]))
                       for (lo, hi), c in zip(MAG_BINS, counts)]
        t_ours = float(np.median(acc["ours"][0]))
        for name, a in acc.items():
            t = float(np.median(a[0]))
            out.append((rate, name, t, t / t_ours, sum(a[1]) / max(1, sum(a[2])),
                        float(np.mean(a[3])), float(np.sqrt(np.mean(np.square(a[4]))))))
    return out, by_mag


_LABELS = {"ours": "ours (extract.fullframe.detect_streaks)",
           "sep": "SEP (Background + extract, 1.5σ)",
           "cold": "ours, first frame at a new rate (filter tables built)"}


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    frames = 1 if opts.quick else 4
    rows, by_mag = bench_fullframe(sensor, frames=frames, repeats=opts.n_repeats(), seed=opts.seed)
    main = Table(
        title=f"Full-frame detection, no prior ({frames} frame(s) per rate, 50 ms)",
        columns=("rate °/s", "detector", "median ms", "× ours", "guide recall", "false / frame",
                 "rms centroid err px"),
        rows=tuple((rate, _LABELS[name], *rest) for rate, name, *rest in rows),
        formats=("g", "", ms, ".2f", ".3f", ".1f", ".3f"), align="rlrrrrr",
        notes=("A guide star is found with a detection within 2 px of its mid-exposure "
               "position; a false detection has no truth star (of any magnitude) within 2 px.  "
               "Ours and SEP are timed alternately on each frame; × ours is the ratio of "
               "medians (SEP / ours = the speed-up).  Frames from the `render` stage.",
               "Guide-star recall by magnitude (found / guide stars in the bin):"))
    mag_rows = []
    for rate in sorted({r[0] for r in by_mag}):
        for name in ("ours", "sep"):
            cells = [f"{f / n:.2f} ({n})" if n else "—" for (rt, nm, _, _, f, n) in by_mag
                     if rt == rate and nm == name]
            mag_rows.append((rate, name, *cells))
    heads = tuple(f"V {lo:g}-{hi:g}" if lo > -2 else f"V ≤ {hi:g}" for lo, hi in MAG_BINS)
    return [main, Table(title="", columns=("rate °/s", "detector", *heads), rows=tuple(mag_rows),
                        formats=("g",), align="rl" + "r" * len(MAG_BINS))]
