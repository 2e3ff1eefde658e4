"""Benchmarks against peers, and accuracy against the Cramér-Rao bound.

    python -m experiments.bench [--quick] [-o BENCH.md] [--seed 0]
    starsmear bench [--quick] [-o BENCH.md]

Prints a Markdown report and writes it to ``-o``.  Every row is measured in
the same run as its comparison, as the median of repeated runs (wall time,
``time.perf_counter``); ratios are of medians.  Sections:

1. render of a full 1024^2 frame (3 deg/s, 50 ms, all noise) vs a naive
   numpy renderer of the same stars (per star: eq (1) sub-stepped along the
   true trail, evaluated separably on the full grid, then plain
   ``Generator.poisson`` + read noise + ADC) and GalSim drawing the same stars
   static (pixel-integrated Gaussians, Poisson noise);
2. the 7 x 7 templates: ``simple`` (eqs 6-9), ``complex`` (eq 4 closed form),
   eq (4) by quadrature;
3. extraction of one frame's tracking windows, every registered method;
4. full-frame detection (:mod:`extract.fullframe`) vs SEP on the same frames;
5. every method's rms error / CRLB (:mod:`extract.crlb`) along and across
   the streak vs rate and magnitude;
6. the wall time of ``starsmear reproduce --frames N``.

GalSim and SEP are bench-only dependencies, imported here.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["run_bench", "main"]

_RATE_AXIS = math.radians(30.0)


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up (caches, imports)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _omega(rate_deg_s: float) -> np.ndarray:
    w = math.radians(rate_deg_s)
    return np.array([w * math.cos(_RATE_AXIS), w * math.sin(_RATE_AXIS), 0.0])


def _scene(sensor, rate_deg_s: float, exposure_s: float, pointing=(1.0, 0.5, 0.2)):
    from starsmear.experiments.runner import _catalog
    from starsmear.sim.attitude import AngularMotion
    from starsmear.sim.scene import Scene

    return Scene.from_pointing(*pointing, sensor=sensor, exposure_s=exposure_s,
                               motion=AngularMotion.constant(_omega(rate_deg_s)),
                               catalog=_catalog())


def _naive_render(truth, sensor, exposure_s, rng):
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


def _galsim_render(truth, sensor, exposure_s, seed):
    import galsim

    img = galsim.ImageF(sensor.width_px, sensor.height_px, scale=1.0)
    for r in truth:
        galsim.Gaussian(sigma=sensor.psf_sigma_px, flux=float(r["FLUX_E"])).drawImage(
            image=img, center=galsim.PositionD(r["X"] + 1.0, r["Y"] + 1.0), add_to_image=True)
    bg = (sensor.background_e_per_px_per_s + sensor.dark_current_e_per_s) * exposure_s
    img.addNoise(galsim.PoissonNoise(galsim.BaseDeviate(seed), sky_level=bg))
    return img.array


def bench_render(sensor, *, repeats: int, seed: int) -> list[tuple]:
    from starsmear.sim.render import render

    T = 0.05
    sc = _scene(sensor, 3.0, T)
    sc0 = _scene(sensor, 0.0, T)
    fr = render(sc, sensor, rng=seed)
    fr0 = render(sc0, sensor, rng=seed)
    rng = np.random.default_rng(seed)
    t_ours = _median_time(lambda: render(sc, sensor, rng=seed), repeats)
    t_ours0 = _median_time(lambda: render(sc0, sensor, rng=seed), repeats)
    t_naive = _median_time(lambda: _naive_render(fr.truth, sensor, T, rng), max(1, repeats // 3))
    t_gs = _median_time(lambda: _galsim_render(fr0.truth, sensor, T, seed), max(1, repeats // 3))
    n = len(fr.truth)
    return [
        (f"ours, smeared 3 °/s 50 ms, all noise ({n} stars)", t_ours, 1.0),
        ("naive numpy, same stars smeared (eq 1 per star on the full grid + Generator.poisson)",
         t_naive, t_naive / t_ours),
        (f"ours, static ({len(fr0.truth)} stars)", t_ours0, t_ours0 / t_ours),
        ("GalSim, same stars static (pixel-integrated Gaussians + PoissonNoise)", t_gs,
         t_gs / t_ours),
    ]


def bench_templates(sensor, *, repeats: int) -> list[tuple]:
    from starsmear.extract.template import (
        complex_template,
        complex_template_quadrature,
        simple_template,
        static_template,
    )

    b = np.array([-6.5, 3.75])  # 3 deg/s, 50 ms streak at 30 deg (7.5 px)
    st = static_template(sensor, flux_e=2e4)
    n = 200

    def many(f):
        return lambda: [f() for _ in range(n)]

    ts = _median_time(many(lambda: simple_template(st, b)), repeats) / n
    tc = _median_time(many(lambda: complex_template(sensor, b, flux_e=2e4)), repeats) / n
    tq = _median_time(lambda: complex_template_quadrature(sensor, b, flux_e=2e4),
                      max(3, repeats // 2))
    return [("simple (eqs 6-9, Bresenham)", ts, 1.0),
            ("complex (eq 4 closed form)", tc, tc / ts),
            ("eq 4 by quadrature (scipy.integrate.quad per pixel)", tq, tq / ts)]


def _guide_windows(frame, sensor, rate_deg_s, T):
    from starsmear.extract.tracking import TrackingConfig, cut_windows, window_size_px

    N = window_size_px(sensor, TrackingConfig(), omega_rad_s=_omega(rate_deg_s), exposure_s=T,
                       frame_interval_s=0.1)
    g = frame.guide
    org = np.floor(np.stack([g["X"], g["Y"]], axis=1) - (N - 1) / 2 + 0.5).astype(np.int64)
    ok = np.all(org >= 0, axis=1) & np.all(org + N <= [sensor.width_px, sensor.height_px], axis=1)
    g, org = g[ok], org[ok]
    blur = np.stack([g["X_END"] - g["X_START"], g["Y_END"] - g["Y_START"]], axis=1)
    return cut_windows(frame.pixels, org, N), org, blur, g, N


def bench_extraction(sensor, *, repeats: int, seed: int,
                     n_windows: int = 77) -> tuple[list[tuple], str]:
    """Every method on ``n_windows`` tracking windows of one rendered frame (the issue's
    "typical field": ~77 guide stars), 3 deg/s, 86 ms, windows sized by the tracking policy."""
    from starsmear.extract.context import FrameContext
    from starsmear.extract.registry import METHODS, get_method
    from starsmear.sim.render import render

    T = 0.086  # the paper's group-1 exposure: 13 px streaks, windows of the tracking policy
    fr = render(_scene(sensor, 3.0, T), sensor, rng=seed)
    win, org, blur, _, N = _guide_windows(fr, sensor, 3.0, T)
    win, org, blur = win[:n_windows], org[:n_windows], blur[:n_windows]
    ctx = FrameContext(sensor=sensor, exposure_s=T, blur_px=blur, omega_rad_s=_omega(3.0))
    rows = []
    for name in METHODS:
        m = get_method(name)
        rows.append((name, _median_time(lambda m=m: m.extract(win, org, ctx), repeats)))
    base = dict(rows).get("simple", rows[0][1])
    return [(n, t, t / base) for n, t in rows], f"{len(org)} windows of {N} x {N} px"


MAG_BINS = ((-2.0, 4.0), (4.0, 5.0), (5.0, 5.5), (5.5, 6.0), (6.0, 6.38))


def bench_fullframe(sensor, *, frames: int, repeats: int, seed: int,
                    rates=(3.0, 5.0, 10.0)) -> tuple[list[tuple], list[tuple]]:
    """Ours vs SEP on the same frames; also ours on a first call at a new rate.

    Returns the timing/recall rows and, per rate, detector and magnitude bin,
    the recall of the guide stars in that bin ``(rate, name, lo, hi, found, n)``.

    ``detect_streaks`` caches its filter tables per streak vector; the
    "cold" row clears that cache before every call (what each frame costs
    when the rate changes by more than 1/32 px of streak between frames).
    """
    import sep

    from starsmear.extract import fullframe
    from starsmear.extract.context import FrameContext
    from starsmear.extract.fullframe import detect_streaks
    from starsmear.extract.matching import match_truth
    from starsmear.sim.render import render

    T = 0.05
    out, by_mag = [], []
    for rate in rates:
        mag = {name: np.zeros((len(MAG_BINS), 2)) for name in ("ours", "sep")}
        sc = _scene(sensor, rate, T)
        ctx = FrameContext.from_rate(sensor, omega_rad_s=_omega(rate), exposure_s=T)
        acc = {"ours": [[], [], [], [], []], "sep": [[], [], [], [], []],
               "cold": [[], [], [], [], []]}
        for k in range(frames):
            fr = render(sc, sensor, rng=seed + k)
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
                t = _median_time(fn, repeats)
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


def bench_crlb(sensor, *, rates, vmags, n_stars: int, seed: int) -> list[tuple]:
    """rms error / CRLB of every method, along and across the streak."""
    from starsmear.extract.context import FrameContext
    from starsmear.extract.crlb import crlb_for_truth
    from starsmear.extract.registry import METHODS, get_method
    from starsmear.extract.tracking import TrackingConfig, window_size_px
    from starsmear.sim.attitude import AngularMotion
    from starsmear.sim.scene import Scene
    from starsmear.sim.windows import render_windows

    T = 0.05
    rng = np.random.default_rng(seed)
    side = int(math.ceil(math.sqrt(n_stars)))
    step = (sensor.width_px - 120) / side
    out = []
    for rate in rates:
        w = _omega(rate)
        N = window_size_px(sensor, TrackingConfig(), omega_rad_s=w, exposure_s=T,
                           frame_interval_s=0.1)
        for v in vmags:
            gx, gy = np.meshgrid(np.arange(side), np.arange(side))
            xy = 60 + step * np.stack([gx.ravel(), gy.ravel()], axis=1)[:n_stars]
            xy = xy + rng.uniform(-0.5, 0.5, xy.shape)
            sc = Scene.from_pixels(xy[:, 0], xy[:, 1], sensor=sensor, exposure_s=T,
                                   vmag=np.full(len(xy), v), motion=AngularMotion.constant(w))
            ws = render_windows(sc, sensor, xy, N, rng=rng)
            by_id = {int(h): i for i, h in enumerate(ws.truth["HIP"])}
            tr = ws.truth[[by_id[int(i) + 1] for i in ws.index]]
            blur = np.stack([tr["X_END"] - tr["X_START"], tr["Y_END"] - tr["Y_START"]], axis=1)
            bound = crlb_for_truth(tr, ws.origins_xy, N, sensor=sensor, exposure_s=T)
            L = np.hypot(blur[:, 0], blur[:, 1])
            u = np.where(L[:, None] > 1e-6, blur / np.maximum(L, 1e-9)[:, None], [1.0, 0.0])
            ctx = FrameContext(sensor=sensor, exposure_s=T, blur_px=blur, omega_rad_s=w)
            cb_a = float(np.sqrt(np.mean(bound["sigma_along_px"] ** 2)))
            cb_c = float(np.sqrt(np.mean(bound["sigma_across_px"] ** 2)))
            for name in METHODS:
                det = get_method(name).extract(ws.pixels, ws.origins_xy, ctx)
                ok = det["ok"]
                e = np.stack([det["x"] - tr["X"], det["y"] - tr["Y"]], axis=1)[ok]
                ea = np.sum(e * u[ok], axis=1)
                ec = e[:, 1] * u[ok, 0] - e[:, 0] * u[ok, 1]
                ra = float(np.sqrt(np.mean(ea ** 2))) if ok.any() else float("nan")
                rc = float(np.sqrt(np.mean(ec ** 2))) if ok.any() else float("nan")
                out.append((rate, v, name, float(ok.mean()), ra, rc, cb_a, cb_c,
                            ra / cb_a, rc / cb_c))
    return out


def bench_reproduce(frames: int) -> float | None:
    """Wall time (s) of ``starsmear reproduce --frames N`` in a temporary folder."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "starsmear", "reproduce", "-o",
               os.path.join(tmp, "out"), "--frames", str(frames), "--no-progress"]
        t0 = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.perf_counter() - t0
    if res.returncode != 0:
        log.warning("reproduce failed: %s", res.stderr.strip().splitlines()[-1:] or res.returncode)
        return None
    return dt


def _ms(t: float) -> str:
    return f"{t * 1e3:.3f}" if t < 0.01 else f"{t * 1e3:.1f}"


def run_bench(*, quick: bool = False, seed: int = 0, reproduce_frames: int | None = None,
              sections: tuple[str, ...] = ("render", "templates", "extract", "fullframe",
                                           "crlb", "reproduce")) -> str:
    """Run the benchmark and return the Markdown report."""
    from starsmear.sim.sensor import Sensor

    sensor = Sensor()
    rep = 3 if quick else 9
    md = [f"# starsmear bench ({'quick' if quick else 'full'}, seed {seed})", "",
          f"Machine: {os.cpu_count()} cores (shared); medians of {rep} repeats unless stated; "
          "ratios are of medians in this run.", ""]
    if "render" in sections:
        md += ["## Render, 1024 x 1024", "", "| renderer | median ms | × ours |", "|---|---:|---:|"]
        md += [f"| {n} | {_ms(t)} | {r:.2f} |" for n, t, r in bench_render(
            sensor, repeats=rep, seed=seed)]
        md.append("")
    if "templates" in sections:
        md += ["## 7 x 7 templates (streak 7.5 px at 30°)", "",
               "| template | median µs | × simple |", "|---|---:|---:|"]
        rows = bench_templates(sensor, repeats=rep)
        md += [f"| {n} | {t * 1e6:.1f} | {r:.1f} |" for n, t, r in rows]
        md += ["", f"quadrature / closed form = **{rows[2][1] / rows[1][1]:.0f}×**", ""]
    if "extract" in sections:
        rows, what = bench_extraction(sensor, repeats=rep, seed=seed)
        md += [f"## Extraction per frame ({what}, 3 °/s, 86 ms)", "",
               "| method | median ms / frame | µs / window | × simple |", "|---|---:|---:|---:|"]
        nwin = int(what.split()[0])
        md += [f"| {n} | {_ms(t)} | {1e6 * t / nwin:.1f} | {r:.2f} |" for n, t, r in rows]
        md.append("")
    if "fullframe" in sections:
        fr = 1 if quick else 4
        md += [f"## Full-frame detection, no prior ({fr} frame(s) per rate, 50 ms)", "",
               "| rate °/s | detector | median ms | × ours | guide recall | false / frame "
               "| rms centroid err px |", "|---:|---|---:|---:|---:|---:|---:|"]
        ff_rows, ff_mag = bench_fullframe(sensor, frames=fr, repeats=rep, seed=seed)
        for rate, name, t, r, rec, fa, err in ff_rows:
            label = {"ours": "ours (extract.fullframe.detect_streaks)",
                     "sep": "SEP (Background + extract, 1.5σ)",
                     "cold": "ours, first frame at a new rate (filter tables built)"}[name]
            md.append(f"| {rate:g} | {label} | {_ms(t)} | {r:.2f} | {rec:.3f} | {fa:.1f} "
                      f"| {err:.3f} |")
        md += ["", "A guide star is found with a detection within 2 px of its mid-exposure "
               "position; a false detection has no truth star (of any magnitude) within 2 px.  "
               "Ours and SEP are timed alternately on each frame; × ours is the ratio of "
               "medians (SEP / ours = the speed-up).", "",
               "Guide-star recall by magnitude (found / guide stars in the bin):", "",
               "| rate °/s | detector | " + " | ".join(f"V {lo:g}-{hi:g}" if lo > -2 else
                                                       f"V ≤ {hi:g}" for lo, hi in MAG_BINS) + " |",
               "|---:|---|" + "---:|" * len(MAG_BINS)]
        for rate in sorted({r[0] for r in ff_mag}):
            for name in ("ours", "sep"):
                cells = [f"{f / n:.2f} ({n})" if n else "—" for (rt, nm, _, _, f, n) in ff_mag
                         if rt == rate and nm == name]
                md.append(f"| {rate:g} | {name} | " + " | ".join(cells) + " |")
        md.append("")
    if "crlb" in sections:
        rates = (3.0,) if quick else (1.0, 3.0, 5.0, 10.0)
        vmags = (3.0, 5.5) if quick else (2.0, 3.0, 4.0, 5.0, 5.5, 6.0)
        n = 60 if quick else 150
        md += [f"## Error / Cramér-Rao bound ({n} stars per cell, 50 ms, windows rendered "
               "with all detector effects)", "",
               "| rate °/s | V | method | found | rms along px | rms across px | CRLB along "
               "| CRLB across | along / CRLB | across / CRLB |",
               "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
        for row in bench_crlb(sensor, rates=rates, vmags=vmags, n_stars=n, seed=seed):
            rate, v, name, found, ra, rc, ca, cc, qa, qc = row
            md.append(f"| {rate:g} | {v:g} | {name} | {found:.2f} | {ra:.4f} | {rc:.4f} | "
                      f"{ca:.4f} | {cc:.4f} | {qa:.2f} | {qc:.2f} |")
        md.append("")
    if "reproduce" in sections:
        nf = reproduce_frames or (2 if quick else 10)
        t = bench_reproduce(nf)
        md += ["## Reproduction", "", "| run | wall s |", "|---|---:|",
               f"| `starsmear reproduce --frames {nf}` | "
               f"{'not measured (failed)' if t is None else f'{t:.1f}'} |", ""]
    return "\n".join(md)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench",
                                 description=__doc__.splitlines()[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    return run(args)


def add_arguments(p) -> None:
    p.add_argument("--quick", action="store_true", help="a reduced run of about a minute")
    p.add_argument("-o", "--output", default="bench.md", metavar="FILE",
                   help="Markdown file to write (default bench.md)")
    p.add_argument("--seed", type=int, default=0, help="seed of the rendered frames")
    p.add_argument("--reproduce-frames", type=int, default=None, metavar="N",
                   help="frames of the timed `starsmear reproduce` (default 10; quick 2)")
    p.add_argument("--sections", default=None,
                   help="comma-separated subset of render,templates,extract,fullframe,crlb,"
                        "reproduce")


def run(args) -> int:
    secs = tuple(args.sections.split(",")) if args.sections else (
        "render", "templates", "extract", "fullframe", "crlb", "reproduce")
    text = run_bench(quick=args.quick, seed=args.seed, reproduce_frames=args.reproduce_frames,
                     sections=secs)
    with open(args.output, "w") as fh:
        fh.write(text + "\n")
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
