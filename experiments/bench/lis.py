"""Section ``lis``: lost in space from one frame, against the issue's targets and peers.

For every rate R of ``lis_rates`` (deg/s) and ``lis_pointings`` random pointings (the
boresight uniform on the sphere, the roll uniform, the rate vector R times a direction
uniform on the sphere: three-axis in general), seed ``seed`` per (rate, pointing): the
pipeline's ``render`` stage on the default sensor at 50 ms, then ``lost_in_space`` and
``score_lis`` (:mod:`pipeline.lis`).  Reported per rate: correct % (within 3 x the
solution's own stated error), wrong % (solved, not within it) and gross % (wrong by
more than 0.1 deg), unsolved %, the median solve time including detection (one
process, OpenCV on one thread), the median attitude errors and the rate error.

Peers, each in its own virtual environment (never in the project's), run on the first
``lis_peer_frames`` frames of every rate by :mod:`.lis_peer_worker`, each with its own
extractor and with our detections; a peer is correct when its boresight is within
0.1 deg of the truth (they state no comparable error; ours is also given by that
test).  Create their environments once, e.g.::

    python3 -m venv /opt/peers/tetra3rs && /opt/peers/tetra3rs/bin/pip install tetra3rs
    python3 -m venv /opt/peers/cedar && /opt/peers/cedar/bin/pip install cedar-solve
    starsmear bench --sections lis --tetra3rs-python /opt/peers/tetra3rs/bin/python \\
                    --cedar-python /opt/peers/cedar/bin/python
"""

from __future__ import annotations

import json
import math
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ._common import BenchOptions, Table

__all__ = ["run_section", "bench_lis", "random_pointing"]

EXPOSURE_S = 0.05
TOL_DEG = 0.1


def random_pointing(rng: np.random.Generator, rate_deg_s: float):
    """(ra, dec, roll) rad and a body rate (rad/s) of magnitude ``rate_deg_s``, random axis."""
    ra = rng.uniform(0.0, 2 * math.pi)
    dec = math.asin(rng.uniform(-1.0, 1.0))
    roll = rng.uniform(0.0, 2 * math.pi)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    return (ra, dec, roll), math.radians(rate_deg_s) * d


def _boresight_err_deg(C_true: np.ndarray, ra_deg: float, dec_deg: float) -> float:
    r, d = math.radians(ra_deg), math.radians(dec_deg)
    u = np.array([math.cos(d) * math.cos(r), math.cos(d) * math.sin(r), math.sin(d)])
    return math.degrees(math.acos(min(1.0, float(u @ C_true[2]))))


def bench_lis(sensor, *, pointings: int, rates, seed: int, peer_frames: int = 0,
              peers: dict | None = None, log=None) -> tuple[list, list, dict]:
    """Ours on ``pointings`` frames per rate; peers on the first ``peer_frames``.

    Returns our rows (rate, summary dict, fixed-tolerance correct fraction, p95 solve s),
    the peer rows (rate, peer, mode, n, correct, wrong, unsolved, median ms, ours' median
    ms on the same frames) and the peers' database build times (s).
    """
    import cv2

    from ...catalog.hipparcos import cache_dir
    from ...catalog.load import load_catalog
    from ...extract.lis import sensor_fov_deg, solve_image
    from ...extract.patterns import (
        build_pattern_database,
        load_pattern_database,
        save_pattern_database,
    )
    from ...pipeline.frame import FrameData
    from ...pipeline.lis import LostInSpace, ScoreLis, summarise_lis
    from ...pipeline.stages import Pipeline, RenderFrame
    from ...sim.attitude import AngularMotion
    from ...sim.scene import Scene
    from ._common import frame_data

    cv2.setNumThreads(1)
    peers = peers or {}
    cat = load_catalog()
    # the database built afresh (its build time), then read back as the cache would be
    db = build_pattern_database(cat, sensor_fov_deg(sensor))
    with tempfile.TemporaryDirectory() as tmp:
        save_pattern_database(db, Path(tmp) / "db.npz")
        t0 = time.perf_counter()
        db = load_pattern_database(Path(tmp) / "db.npz")
        db_s = time.perf_counter() - t0
    render = Pipeline([RenderFrame()])
    solve = Pipeline([LostInSpace(db=db), ScoreLis()], given=("frame", "sensor", "rng"))
    ours, peer_rows, builds = [], [], {"ours: built": db.build_s, "ours: read back": db_s}
    fov_h = math.degrees(2 * math.atan(sensor.width_px / 2 / sensor.focal_length_px))
    for ri, rate in enumerate(rates):
        scores, truths, keep, warm = [], [], [], []
        for i in range(pointings):
            rng = np.random.default_rng([seed, ri, i])
            (ra, dec, roll), w = random_pointing(rng, rate)
            sc = Scene.from_pointing(ra, dec, roll, sensor=sensor, exposure_s=EXPOSURE_S,
                                     motion=AngularMotion.constant(w), catalog=cat)
            fr = render.run(frame_data(sensor, sc, rng)).frame
            out = solve.run(FrameData(sensor=sensor, frame=fr))
            scores.append(out.scores[0])
            # the same frame again: the detector's filter tables of this streak are cached,
            # as for a tracker's next frame at a steady rate
            t_w = time.perf_counter()
            solve_image(fr.pixels, sensor, exposure_s=EXPOSURE_S, db=db)
            warm.append(time.perf_counter() - t_w)
            truths.append(fr.attitude_mid)
            if i < peer_frames:
                det = out.solution.detections
                order = np.argsort(-det["flux"], kind="stable")
                keep.append((fr.pixels, det["x"][order], det["y"][order], det["flux"][order]))
            if log and (i + 1) % 100 == 0:
                log.info("lis: %g deg/s, %d / %d", rate, i + 1, pointings)
        summ = summarise_lis(scores)
        fixed = [s.solved and max(s.cross_boresight_arcsec, s.roll_arcsec) <= TOL_DEG * 3600
                 for s in scores]
        t = [s.t_solve_s for s in scores]
        ours.append((rate, summ, float(np.mean(fixed)), float(np.percentile(t, 95)),
                     float(np.median(warm))))
        if keep and peers:
            ours_ms = float(np.median(t[:len(keep)])) * 1e3
            for name, py in peers.items():
                recs, b = _run_peer(name, py, keep, fov_h, cache_dir() / "peers")
                builds[name] = max(builds.get(name, 0.0), b)   # the first call builds
                for mode in ("own", "ours"):
                    rr = [r for r in recs if r["mode"] == mode]
                    ok = wrong = 0
                    for r in rr:
                        if r["solved"]:
                            e = _boresight_err_deg(truths[r["frame"]], r["ra_deg"], r["dec_deg"])
                            ok += e <= TOL_DEG
                            wrong += e > TOL_DEG
                    n = len(rr)
                    peer_rows.append((rate, name, mode, n, ok / n, wrong / n,
                                      (n - ok - wrong) / n,
                                      float(np.median([r["t_ms"] for r in rr])), ours_ms,
                                      _statuses(rr)))
    return ours, peer_rows, builds


#: the robustness rows' detector: hot pixels and cosmic rays (10x a LEO rate) added
HOSTILE = {"hot_pixel_fraction": 2e-4, "cosmic_rate_per_cm2_s": 50.0}


def bench_hostile(sensor, *, pointings: int, rate: float, seed: int) -> dict:
    """Ours at ``rate`` on a detector with :data:`HOSTILE` false sources (same stages)."""
    import dataclasses

    from ...catalog.load import load_catalog
    from ...extract.lis import sensor_fov_deg
    from ...extract.patterns import pattern_database
    from ...pipeline.frame import FrameData
    from ...pipeline.lis import LostInSpace, ScoreLis, summarise_lis
    from ...pipeline.stages import Pipeline, RenderFrame
    from ...sim.attitude import AngularMotion
    from ...sim.scene import Scene
    from ._common import frame_data

    hs = dataclasses.replace(sensor, **HOSTILE)
    cat = load_catalog()
    db = pattern_database(sensor_fov_deg(hs))
    render = Pipeline([RenderFrame()])
    solve = Pipeline([LostInSpace(db=db), ScoreLis()], given=("frame", "sensor", "rng"))
    scores = []
    for i in range(pointings):
        rng = np.random.default_rng([seed, 99, i])
        (ra, dec, roll), w = random_pointing(rng, rate)
        sc = Scene.from_pointing(ra, dec, roll, sensor=hs, exposure_s=EXPOSURE_S,
                                 motion=AngularMotion.constant(w), catalog=cat)
        fr = render.run(frame_data(hs, sc, rng)).frame
        scores.append(solve.run(FrameData(sensor=hs, frame=fr)).scores[0])
    return summarise_lis(scores)


def _statuses(recs) -> str:
    st: dict = {}
    for r in recs:
        if not r["solved"]:
            k = r.get("status", "no match")
            st[k] = st.get(k, 0) + 1
    return ", ".join(f"{k} {v}" for k, v in sorted(st.items())) or "—"


def _run_peer(name: str, python: str, frames: list, fov_deg: float, cache: Path):
    """The peer's records on ``frames`` [(image, x, y, flux)], via :mod:`.lis_peer_worker`."""
    m = max(len(f[1]) for f in frames)

    def pad(j):
        a = np.full((len(frames), max(m, 1)), np.nan)
        for k, f in enumerate(frames):
            a[k, :len(f[j])] = f[j]
        return a

    worker = Path(__file__).with_name("lis_peer_worker.py")
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "frames.npz", Path(tmp) / "out.json"
        np.savez(src, images=np.stack([f[0] for f in frames]), fov_deg=fov_deg, cx=pad(1),
                 cy=pad(2), cf=pad(3))
        subprocess.run([python, str(worker), name, str(src), str(dst), str(cache)], check=True,
                       env={"OMP_NUM_THREADS": "1", "RAYON_NUM_THREADS": "1",
                            "PATH": "/usr/bin:/bin"})
        res = json.loads(dst.read_text())
    return res["records"], float(res["build_s"])


def _pct(v: float) -> str:
    return "—" if v != v else f"{100 * v:.1f}"


def run_section(opts: BenchOptions, sensor) -> list[Table]:
    import logging

    from ...pipeline.lis import CALIBRATED

    n = opts.lis_pointings if opts.lis_pointings is not None else (20 if opts.quick else 1000)
    pf = opts.lis_peer_frames if opts.lis_peer_frames is not None else (5 if opts.quick else 100)
    peers = {k: v for k, v in (("tetra3rs", opts.tetra3rs_python),
                               ("cedar", opts.cedar_python)) if v}
    ours, peer_rows, builds = bench_lis(sensor, pointings=n, rates=opts.lis_rates,
                                        seed=opts.seed, peer_frames=pf if peers else 0,
                                        peers=peers, log=logging.getLogger(__name__))
    nh = max(1, n // 5)
    hostile = [(r, bench_hostile(sensor, pointings=nh, rate=r, seed=opts.seed))
               for r in (0.0, 10.0)]
    main = Table(
        title=f"Lost in space, one frame ({n} random pointings per rate, 50 ms, default sensor)",
        columns=("rate °/s", "correct %", "wrong %", "gross %", "unsolved %",
                 "correct % (≤0.1°)", "median solve ms", "p95 ms", "tables cached ms",
                 "cross-bore ″", "roll ″", "z cross", "z roll",
                 "matched", "rate err °/s"),
        rows=tuple((r, _pct(s["correct"]), _pct(s["wrong"]), _pct(s["gross"]),
                    _pct(s["unsolved"]), _pct(fx), f"{s['t_solve_s'] * 1e3:.1f}",
                    f"{p95 * 1e3:.1f}", f"{tw * 1e3:.1f}", s["cross_boresight_arcsec"],
                    s["roll_arcsec"], s["z_cross"], s["z_roll"], s["stars_matched"],
                    s["rate_err_deg_s"])
                   for r, s, fx, p95, tw in ours),
        formats=("g", "", "", "", "", "", "", "", "", ".1f", ".1f", ".2f", ".2f", ".0f", ".3f"),
        notes=("Correct: solved with the cross-boresight error ≤ 3·sqrt(σx² + σy²) and the "
               "roll error ≤ 3·σz of the solution's own covariance; wrong: solved and not "
               "correct; gross: wrong by more than 0.1°.  Solve time: `solve_image` wall "
               "time, blob + streak-field estimate + full-frame detection + identification "
               "+ attitude, one process, OpenCV on one thread; a new rate's detector filter "
               "tables are built in it (`extract.fullframe`, cached per streak); 'tables "
               "cached': the same frame solved again (a steady rate).  Errors: medians of the "
               "solved frames; rate error: |ω̂ ∓ ω| (the image gives ω up to sign).  "
               "z cross, z roll: the medians of the errors over their own stated sigmas "
               f"(sqrt(σx² + σy²), σz); errors that follow the stated covariance give "
               f"{CALIBRATED['z_cross']:.2f} and {CALIBRATED['z_roll']:.2f}, and are "
               f"outside the 3σ test of 'correct' {100 * CALIBRATED['wrong']:.2f} % of the "
               "time by chance (2Φ(-3) + e⁻⁹): a 'wrong' that is not gross is such a tail, "
               "an honest covariance is wrong that often, and only a misidentification is "
               "gross.  Targets: correct ≥ 99.5 % at 0-5 °/s, ≥ 99 % at 10 °/s, "
               "wrong ≤ 0.1 %, median ≤ 15 ms.",
               "Pattern database: " + ", ".join(f"{k} {v:.1f} s" for k, v in builds.items())))
    tables = [main, Table(
        title=f"Lost in space with false sources ({nh} pointings per rate)",
        columns=("rate °/s", "correct %", "wrong %", "gross %", "unsolved %", "median solve ms"),
        rows=tuple((r, _pct(h["correct"]), _pct(h["wrong"]), _pct(h["gross"]),
                    _pct(h["unsolved"]), f"{h['t_solve_s'] * 1e3:.1f}") for r, h in hostile),
        notes=(f"The default sensor with {HOSTILE['hot_pixel_fraction']:g} of its pixels hot "
               f"and {HOSTILE['cosmic_rate_per_cm2_s']:g} cosmic-ray hits per cm² per s "
               "(about 8 tracks a 50 ms frame, 10x a LEO rate); other pointings (seed part 99).",))]
    if peer_rows:
        tables.append(Table(
            title="Peers on the same frames (first frames of each rate)",
            columns=("rate °/s", "solver", "centroids", "frames", "correct %", "wrong %",
                     "unsolved %", "median ms", "ours median ms", "failures"),
            rows=tuple((r, p, "own extractor" if m == "own" else "ours", k, _pct(c), _pct(w),
                        _pct(u), f"{t:.1f}", f"{o:.1f}", st)
                       for r, p, m, k, c, w, u, t, o, st in peer_rows),
            notes=("A peer is correct when its boresight is within 0.1° of the truth.  Peer "
                   "times: extraction (own extractor) + solve in the peer's process; with our "
                   "centroids the solve alone.  Ours: the median of `solve_image` on the same "
                   "frames.",)))
    return tables
