"""The reproduction of the paper's Tables 2-7 and Figures 6-7.

The experiments are data: ``experiments/table2.toml`` ... ``table7.toml``
(one per paper table) plus ``experiments/paper_common.toml`` (our choices
for what the paper does not give, shared by every table).  Tables that
share their conditions (2-4: group 1, 5-7: group 2) run as one grid, so
the three methods — and ours, as extra rows — see the same frames, as in
the paper.  Each group is a sweep (:func:`experiments.sweep.run_sweep`):
resumable, parallel, the same code path as ``starsmear sweep``.
"""

from __future__ import annotations

import csv
import logging
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from ..core import validate
from ..core.files import check_output_folder, os_error
from .grid import Grid
from .results_io import write_rows
from .runner import summary_rows
from .sweep import check_size, parts_dir, read_records, run_sweep

__all__ = ["run_reproduce", "load_tables", "paper_rows", "PAPER_COLUMNS", "EXTRA_METHODS"]

log = logging.getLogger(__name__)

PAPER_COLUMNS = ["table", "method", "sweep", "angular_rate_deg_s", "exposure_ms",
                 "err_mean_arcsec", "err_3sigma_arcsec", "rate_mean", "rate_max", "rate_min",
                 "time_100_frames_s"]
#: our stronger methods, reported beside the paper's (not in tables.csv)
EXTRA_METHODS = ("streak", "mlfit", "traditional_partial")
PAPER_METHODS = ("simple", "complex", "traditional")


def _read_toml(name: str) -> dict:
    with resources.files("starsmear.experiments").joinpath(name).open("rb") as fh:
        return tomllib.load(fh)


def load_tables() -> dict[int, dict]:
    """The six table files, each merged over paper_common.toml."""
    common = _read_toml("paper_common.toml")
    out = {}
    for t in range(2, 8):
        d = {**common, **_read_toml(f"table{t}.toml")}
        for key in ("sensor", "tracking", "atmosphere"):
            d[key] = {**common.get(key, {}), **_read_toml(f"table{t}.toml").get(key, {})}
        out[t] = d
    return out


def paper_rows() -> list[dict]:
    """The paper's 18 rows (transcribed into experiments/data/paper_tables.csv)."""
    with resources.files("starsmear.experiments").joinpath("data/paper_tables.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k in PAPER_COLUMNS:
            if k not in ("method", "sweep"):
                r[k] = float(r[k])
        r["table"] = int(r["table"])
    return rows


def _groups(tables: dict[int, dict]) -> list[tuple[list[int], dict]]:
    groups: dict[tuple, list[int]] = {}
    for t, d in tables.items():
        key = (tuple(d["rates_deg_s"]), tuple(d["exposures_ms"]))
        groups.setdefault(key, []).append(t)
    out = []
    for ts in groups.values():
        d = dict(tables[ts[0]])
        methods = [tables[t]["methods"][0] for t in ts]
        d["methods"] = methods + [m for m in EXTRA_METHODS if m not in methods]
        d.pop("table", None)
        out.append((ts, d))
    return out


def _group_grids(tables: dict[int, dict], *, frames: int, seed: int,
                 extra_methods: bool) -> list[tuple[list[int], Grid]]:
    out = []
    for ts, d in _groups(tables):
        if not extra_methods:
            d["methods"] = [m for m in d["methods"] if m in PAPER_METHODS]
        d.update(frames=frames, seed=seed)
        out.append((ts, Grid.from_mapping(d, source=f"tables {ts}")))
    return out


def run_reproduce(out_dir: str | Path, *, frames: int = 100, seed: int = 0,
                  workers: int | None = None, resume: bool = False, progress: bool | None = None,
                  extra_methods: bool = True) -> Path:
    """Run the six tables and write tables.csv, table2-7.md, fig6/7.png and report.md."""
    out = Path(out_dir)
    validate.whole("`frames`", frames, minimum=1, maximum=validate.MAX_FRAMES)
    validate.seed("`seed`", seed)
    if workers is not None:
        validate.whole("`workers`", workers, minimum=1)
    for _, grid in _group_grids(load_tables(), frames=frames, seed=seed,
                                extra_methods=extra_methods):
        check_size(grid)  # every group fits, before the first one runs
    check_output_folder(out)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise os_error(exc, out, action="create") from None
    try:
        return _reproduce(out, frames=frames, seed=seed, workers=workers, resume=resume,
                          progress=progress, extra_methods=extra_methods)
    except BaseException:
        if created and not any(out.iterdir()):  # a failure before any work: leave nothing
            out.rmdir()
        raise


def _reproduce(out: Path, *, frames: int, seed: int, workers: int | None, resume: bool,
               progress: bool | None, extra_methods: bool) -> Path:
    tables = load_tables()
    paper = paper_rows()
    all_rows: dict[tuple[int, str], dict] = {}
    group_rows: list[dict] = []
    curves: dict[int, dict] = {}
    grids: list[tuple[list[int], Grid]] = []
    for gi, (ts, grid) in enumerate(_group_grids(tables, frames=frames, seed=seed,
                                                 extra_methods=extra_methods), start=1):
        grids.append((ts, grid))
        res = out / f"group{gi}.csv"
        run_sweep(grid, res, workers=workers, resume=resume and parts_dir(res).exists(),
                  overwrite=not resume, progress=progress,
                  label=f"reproduce group {gi} (tables {ts[0]}-{ts[-1]})")
        records = read_records(res)
        rows = summary_rows(grid, records)
        group_rows.extend(rows)
        conds = grid.conditions()
        for t in ts:
            method = tables[t]["methods"][0]
            for cond in conds:
                row = next(r for r in rows if r["method"] == method
                           and r["angular_rate_deg_s"] == cond.rate_deg_s
                           and r["exposure_ms"] == cond.exposure_ms)
                printed = (tables[t].get("paper_exposures_ms") or tables[t]["exposures_ms"])[
                    list(tables[t]["exposures_ms"]).index(cond.exposure_ms)]
                all_rows[(t, f"{cond.rate_deg_s:g}/{printed:g}")] = {
                    **row, "table": t, "sweep": tables[t]["sweep"], "exposure_ms": printed}
        for ci, cond in enumerate(conds):
            label = (f"{cond.rate_deg_s:g} °/s" if tables[ts[0]]["sweep"] == "rate"
                     else f"{cond.exposure_ms:g} ms")
            curves.setdefault(gi, {})[label] = {}
            for m in grid.methods:
                recs = sorted((r for r in records if r["cond"] == ci and r["method"] == m),
                              key=lambda r: r["frame"])
                curves[gi][label][m] = np.array([np.nan if r["err_arcsec"] is None
                                                 else r["err_arcsec"] for r in recs])
    ours = [all_rows[(p["table"], f"{p['angular_rate_deg_s']:g}/{p['exposure_ms']:g}")]
            for p in paper]
    write_rows(ours, PAPER_COLUMNS, out / "tables.csv")
    from .plots import plot_frame_errors
    from .report import write_report, write_table_md

    for t in range(2, 8):
        write_table_md(t, [r for r in ours if r["table"] == t], tables[t], out / f"table{t}.md")
    plot_frame_errors(curves[1], out / "fig6.png",
                      title="Angular-distance error per frame, 86 ms, three rates (cf. paper Fig. 6)")
    plot_frame_errors(curves[2], out / "fig7.png",
                      title="Angular-distance error per frame, 3.1 °/s, three exposures "
                            "(cf. paper Fig. 7)")
    from .ablation import HEADLINE, run_ablation

    head = next(g for ts, g in grids if HEADLINE[0] in ts)
    ablation = run_ablation(head, frames=frames, workers=workers)
    write_report(out / "report.md", paper=paper, ours=ours, group_rows=group_rows,
                 grids=grids, frames=frames, seed=seed, ablation=ablation)
    return out


