"""Figures: sweep curves and heat maps, and the paper's Figures 6-7 (per-frame errors)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.errors import StarsmearError

__all__ = ["plot_sweep", "plot_frame_errors", "extra_axes"]


def _save(fig, out: Path) -> None:
    """Save a PNG atomically (core.files: no partial file, the umask's mode) and close it."""
    from ..core.files import atomic_write

    plt = _pyplot()
    try:
        with atomic_write(out, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def extra_axes(rows: list[dict]) -> list[str]:
    """The columns of a results file that are extra grid axes (``vary``), in file order."""
    from ..pipeline.scoring import SUMMARY_COLUMNS

    base = {"angular_rate_deg_s", "exposure_ms", "rate_axis_deg", "method", "table", "sweep",
            *SUMMARY_COLUMNS}
    return [k for k in rows[0] if k not in base] if rows else []


def plot_sweep(rows: list[dict], out: Path) -> Path:
    """Error and extraction rate vs rate per method (a curve per exposure), and a
    rate x exposure heat map of the best method's mean error; with extra grid axes
    (``vary``), one row of these panels (a facet) per combination of their values."""
    need = ("angular_rate_deg_s", "exposure_ms", "method", "err_mean_arcsec", "rate_mean")
    if not rows or any(k not in rows[0] for k in need):
        raise StarsmearError(f"not a sweep results file (needs columns {', '.join(need)})")
    plt = _pyplot()
    extras = extra_axes(rows)
    combos = list(dict.fromkeys(tuple(str(r[k]) for k in extras) for r in rows))
    fig, axes = plt.subplots(len(combos), 3, figsize=(16, 4.8 * len(combos)),
                             constrained_layout=True, squeeze=False)
    for ax_row, combo in zip(axes, combos):
        sel = [r for r in rows if tuple(str(r[k]) for k in extras) == combo]
        _sweep_panels(plt, ax_row, sel, ", ".join(f"{k}={v}" for k, v in zip(extras, combo)))
    out = Path(out)
    _save(fig, out)
    return out


def _sweep_panels(plt, axes, rows: list[dict], facet: str) -> None:
    suffix = f" ({facet})" if facet else ""
    methods = sorted({str(r["method"]) for r in rows})
    rates = sorted({float(r["angular_rate_deg_s"]) for r in rows})
    exps = sorted({float(r["exposure_ms"]) for r in rows})
    styles = ["-", "--", ":", "-."]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for mi, m in enumerate(methods):
        for ei, e in enumerate(exps):
            sel = sorted((r for r in rows if r["method"] == m and float(r["exposure_ms"]) == e),
                         key=lambda r: float(r["angular_rate_deg_s"]))
            if not sel:
                continue
            x = [float(r["angular_rate_deg_s"]) for r in sel]
            kw = dict(color=colours[mi % len(colours)], ls=styles[ei % len(styles)], marker="o", ms=3,
                      label=f"{m}, {e:g} ms")
            axes[0].plot(x, [float(r["err_mean_arcsec"]) for r in sel], **kw)
            axes[1].plot(x, [float(r["rate_mean"]) for r in sel], **kw)
    axes[0].set(xlabel="angular rate (°/s)", ylabel="angular-distance error, eq (15) (arcsec)",
                yscale="log")
    axes[0].set_title("error vs rate" + suffix, fontsize=9)
    axes[1].set(xlabel="angular rate (°/s)", ylabel="extraction rate (extracted / guide stars)",
                ylim=(0, 1.02))
    axes[1].set_title("extraction rate vs rate" + suffix, fontsize=9)
    for ax in axes[:2]:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=1 + len(methods) // 4)
    grid = np.full((len(exps), len(rates)), np.nan)
    best = [["" for _ in rates] for _ in exps]
    for r in rows:
        i, j = exps.index(float(r["exposure_ms"])), rates.index(float(r["angular_rate_deg_s"]))
        v = float(r["err_mean_arcsec"])
        if math.isfinite(v) and not (v >= grid[i, j]):
            grid[i, j], best[i][j] = v, str(r["method"])
    im = axes[2].imshow(grid, origin="lower", aspect="auto", cmap="viridis",
                        extent=(-0.5, len(rates) - 0.5, -0.5, len(exps) - 0.5))
    axes[2].set_xticks(range(len(rates)), [f"{r:g}" for r in rates])
    axes[2].set_yticks(range(len(exps)), [f"{e:g}" for e in exps])
    for i in range(len(exps)):
        for j in range(len(rates)):
            if best[i][j]:
                axes[2].text(j, i, f"{grid[i, j]:.1f}\n{best[i][j]}", ha="center", va="center",
                             fontsize=6, color="w")
    axes[2].set(xlabel="angular rate (°/s)", ylabel="exposure (ms)")
    axes[2].set_title("best method's error (arcsec)" + suffix, fontsize=9)
    plt.colorbar(im, ax=axes[2], label="eq (15) error (arcsec)")


def plot_frame_errors(curves: dict[str, dict[str, np.ndarray]], out: Path, *, title: str) -> Path:
    """Per-frame eq (15) error, one panel per condition, one curve per method.

    ``curves[condition_label][method] = (frames,) array in arcsec``.
    """
    plt = _pyplot()
    n = len(curves)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 4), sharey=True, constrained_layout=True,
                             squeeze=False)
    for ax, (label, by_method) in zip(axes[0], curves.items()):
        for m, err in by_method.items():
            ours = m not in ("simple", "complex", "traditional")
            ax.plot(np.arange(1, len(err) + 1), err, lw=1.0 if ours else 1.3,
                    ls="--" if ours else "-", label=f"{m} (ours)" if ours else m)
        ax.set(title=label, xlabel="frame", ylabel="angular-distance error (arcsec)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    _save(fig, Path(out))
    return Path(out)
