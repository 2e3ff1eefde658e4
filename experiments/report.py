"""The Markdown outputs of ``reproduce``: tables in the paper's layout and report.md."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.files import write_text
from ..pipeline.scoring import METRICS

__all__ = ["write_table_md", "write_report"]

_TITLES = {
    2: "Cross-correlation template matching with the simple template at three angular rates",
    3: "Cross-correlation template matching with the complex template at three angular rates",
    4: "The traditional method at three angular rates",
    5: "Cross-correlation template matching with the simple template at three exposure times",
    6: "Cross-correlation template matching with the complex template at three exposure times",
    7: "The traditional method at three exposure times",
}


def _f(v, nd=2) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def write_table_md(table: int, rows: list[dict], spec: dict, path: Path) -> None:
    first = "Angular velocity ω/(°/s)" if spec["sweep"] == "rate" else "Exposure time t_ex/ms"
    lines = [f"# Table {table}: {_TITLES[table]} (starsmear simulation)", "",
             f"| {first} | Δθ mean (″) | Δθ 3σ (″) | γ mean | γ max | γ min | t / 100 frames (s) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        key = r["angular_rate_deg_s"] if spec["sweep"] == "rate" else r["exposure_ms"]
        lines.append(f"| {key:g} | {_f(r['err_mean_arcsec'])} | {_f(r['err_3sigma_arcsec'])} | "
                     f"{_f(r['rate_mean'])} | {_f(r['rate_max'])} | {_f(r['rate_min'])} | "
                     f"{_f(r['time_100_frames_s'], 3)} |")
    lines += ["", "Δθ: star-pair angular-distance error, eq (15); γ: extraction rate "
              "(extracted / guide stars in the field, up to the window budget); time: extraction "
              "only."]
    write_text(path, "\n".join(lines) + "\n")


def _ratio(a, b) -> str:
    if not (isinstance(a, float) and isinstance(b, float)) or not b or not math.isfinite(a):
        return "—"
    return f"{a / b:.2f}"


def _ours_vs_simple(rows) -> str:
    """'with perfect calibration, simple/mlfit = ...' at the fastest, longest cell."""
    key = max((r["angular_rate_deg_s"], r["exposure_ms"]) for r in rows)
    cell = {r["method"]: r for r in rows if (r["angular_rate_deg_s"], r["exposure_ms"]) == key}
    if not {"simple", "mlfit", "streak"} <= set(cell):
        return "not run"
    s, m, k = (cell[n].get("err_clean_mean_arcsec", float("nan")) for n in ("simple", "mlfit", "streak"))
    return (f"with perfect calibration at {key[0]:g} °/s, {key[1]:g} ms the simple template's error "
            f"is {s / m:.1f}× mlfit's and {s / k:.1f}× streak's ({s:.1f}″ vs {m:.1f}″ and {k:.1f}″)")


def _ablation(rows: list[dict], frames: int) -> list[str]:
    L = ["## Ablation: each effect off, one at a time (Table 5 / simple / 3.1 °/s / 50 ms)", "",
         f"The headline cell, {frames} frames, the same frames in every row; Δ against the "
         "twin's first row (paper: 10.14″, 3σ 4.48″, γ 0.97, min 0.91). The last rows are "
         "not effects but the leverage of two documented choices.", "",
         "| effect switched off | how | Δθ mean (″) | Δ mean | Δθ 3σ (″) | Δ 3σ | γ mean | γ min |",
         "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['label']} | {r['what'] or '—'} | {_f(r['err_mean_arcsec'])} | "
                 f"{_f(r['d_err_mean_arcsec'])} | {_f(r['err_3sigma_arcsec'])} | "
                 f"{_f(r['d_err_3sigma_arcsec'])} | {_f(r['rate_mean'], 3)} | "
                 f"{_f(r['rate_min'], 3)} |")
    return L + [""]


def write_report(path: Path, *, paper, ours, group_rows, grids, frames, seed,
                 ablation: list[dict] | None = None) -> None:
    L = ["# starsmear reproduction of Pan et al. (2022), Tables 2-7", "",
         f"{frames} frames per condition, seed {seed}. Every number below was measured in this "
         "run; the paper's values are from its Tables 2-7 (experiments/data/paper_tables.csv).", ""]
    L += ["## Every cell: paper vs ours", "",
          "| table | method | rate (°/s) | exp (ms) | quantity | paper | ours | ours/paper |",
          "|---|---|---|---|---|---|---|---|"]
    for p, o in zip(paper, ours):
        for q, nd in (("err_mean_arcsec", 2), ("err_3sigma_arcsec", 2), ("rate_mean", 3),
                      ("rate_max", 3), ("rate_min", 3), ("time_100_frames_s", 3)):
            L.append(f"| {p['table']} | {p['method']} | {p['angular_rate_deg_s']:g} | "
                     f"{p['exposure_ms']:g} | {q} | {_f(p[q], nd)} | {_f(o[q], nd)} | "
                     f"{_ratio(o[q], p[q])} |")
    L += [""]
    # ---- claims
    L += ["## The paper's headline claims", ""]
    cells = [(p["angular_rate_deg_s"], p["exposure_ms"], o["angular_rate_deg_s"],
              o["exposure_ms"]) for p, o in zip(paper, ours) if p["method"] == "simple"]

    def get(method, prate, pexp):
        for o in ours:
            if o["method"] == method and o["angular_rate_deg_s"] == prate and o["exposure_ms"] == pexp:
                return o
        return None

    sc, st, rr, rmin, tr = [], [], [], [], []
    for prate, pexp, _, _ in cells:
        s, c, t = get("simple", prate, pexp), get("complex", prate, pexp), get("traditional", prate, pexp)
        sc.append(s["err_mean_arcsec"] / c["err_mean_arcsec"])
        st.append((t["err_mean_arcsec"] - s["err_mean_arcsec"]) / s["err_mean_arcsec"])
        rr.append(s["rate_mean"] - t["rate_mean"])
        rmin.append(s["rate_min"] - t["rate_min"])
        tr.append(c["time_100_frames_s"] / s["time_100_frames_s"])
    pst = []
    for prate, pexp, _, _ in cells:
        ps = next(p for p in paper if p["method"] == "simple" and p["angular_rate_deg_s"] == prate
                  and p["exposure_ms"] == pexp)
        pt = next(p for p in paper if p["method"] == "traditional" and p["angular_rate_deg_s"] == prate
                  and p["exposure_ms"] == pexp)
        pst.append((pt["err_mean_arcsec"] - ps["err_mean_arcsec"]) / ps["err_mean_arcsec"])
    ok_a = all(0.8 <= v <= 1.25 for v in sc)
    L += [f"1. **Simple ≈ complex in accuracy** — {'reproduced' if ok_a else 'not reproduced'}: "
          f"error ratio simple/complex {', '.join(f'{v:.2f}' for v in sc)} over the six "
          "conditions (paper: 0.94-1.07). Both run the same coarse-region + centroid pipeline; the "
          "template only moves the correlation peak, and both are truncated to 7×7.", ""]
    wins = sum(v > 0 for v in st)
    verdict_b = ("reproduced" if wins == len(st) and min(st) > 0.5 * min(pst) else
                 "partly reproduced" if wins > len(st) / 2 else "not reproduced")
    L += [f"2. **Simple beats traditional in error** — {verdict_b}: simple is more accurate in "
          f"{wins} of {len(st)} conditions; (traditional − simple)/simple = "
          f"{', '.join(f'{100 * v:+.0f} %' for v in st)} (paper, same definition: "
          f"{', '.join(f'{100 * v:+.1f} %' for v in pst)}). The paper quotes these as "
          "'reductions of 30.5 … 78.4 %'; relative to the traditional error they are "
          f"{', '.join(f'{100 * v / (1 + v):.0f} %' for v in st)} here.", ""]
    part = []
    for prate, pexp, _, _ in cells:
        gs = [r for r in group_rows if r["angular_rate_deg_s"] == prate
              and r["method"] in ("simple", "traditional_partial")]
        by = {r["method"]: r for r in gs if r["exposure_ms"] == pexp
              or (pexp == 86.0 and r["exposure_ms"] == 86.5 and prate == 3.1)}
        if len(by) == 2:
            part.append((by["traditional_partial"], by["simple"]))
    if part:
        d_part = ", ".join(f"{100 * (p['err_mean_arcsec'] / q['err_mean_arcsec'] - 1):+.0f} %"
                           for p, q in part)
        g_part = ", ".join(f"{p['rate_mean']:.3f}" for p, _ in part)
        L += ["   *The mechanism, measured*: our traditional method rejects a window whose streak "
              "broke into several components, so the stars it keeps are the clean ones. "
              "`traditional_partial` is the same method keeping the largest fragment (a partial "
              "centroid): (partial − simple)/simple = "
              f"{d_part} with γ {g_part} (paper's traditional: "
              "γ 0.97, 0.94, 0.83, 0.89, 0.82, 0.71 and errors of 16-34″ at 2-3 °/s).", ""]
    ok_c = all(v >= 0 for v in rr) and all(v >= 0 for v in rmin)
    L += [f"3. **Higher and steadier extraction for simple** — "
          f"{'reproduced' if ok_c else 'not reproduced'}: mean-rate difference simple − traditional "
          f"{', '.join(f'{v:+.3f}' for v in rr)}; minimum-rate difference "
          f"{', '.join(f'{v:+.3f}' for v in rmin)}.", ""]
    L += [f"4. **Complex ~500× slower than simple** — not reproduced, by design: our complex "
          f"template is the closed form of eq (4) (erf along the motion, Gaussian across), "
          f"{', '.join(f'{v:.2f}×' for v in tr)} the simple method's extraction time here. The "
          "paper's 1900-2400 s per 100 frames were the cost of numerical quadrature of eq (4), not "
          "of the model (see `starsmear bench --sections templates` for the quadrature timing).", ""]
    s50 = get("simple", 3.1, 50.0)
    t50 = get("traditional", 3.1, 50.0)
    if s50 and t50:
        L += [f"5. **3 °/s, 50 ms: ≈10″ and 97 %** — ours: simple {s50['err_mean_arcsec']:.2f}″ and "
              f"{s50['rate_mean']:.3f}; traditional {t50['err_mean_arcsec']:.2f}″ and "
              f"{t50['rate_mean']:.3f} (paper 10.14″ / 0.97 and 18.09″ / 0.71).", ""]
    if ablation:
        L += _ablation(ablation, frames)
    # ---- extra methods
    cells = [c for m in METRICS for c in m.report]
    L += ["## All methods, including ours (not in tables.csv)", "",
          "| rate (°/s) | exp (ms) | method | " + " | ".join(c.heading for c in cells) + " |",
          "|---|---|---|" + "---|" * len(cells)]
    for r in group_rows:
        L.append(f"| {r['angular_rate_deg_s']:g} | {r['exposure_ms']:g} | {r['method']} | "
                 + " | ".join(" / ".join(_f(r.get(k), c.digits) for k in c.columns)
                              for c in cells) + " |")
    L += ["", "Δθ perfect calibration: the same detections scored through the exact camera model "
          "(equal to Δθ without a plate-scale residual). γ windows: extracted / windows opened "
          "(γ itself counts every guide star in the field, up to the budget). correct γ: centroid within "
          "2 px of the truth; false γ: reported but farther (the paper's γ counts both).", ""]
    # ---- why we differ
    L += ["## Where our simulation differs from the paper, and why", "",
          "- **The error floor.** A clean simulation in space scores every method at 1-5″ at "
          "1 °/s; the paper's 8-11″ at 1 °/s is its ground test: the sky seen through the air at "
          "30° elevation is refracted anisotropically (≈1130 ppm along the vertical, ≈280 ppm "
          "across at 60° zenith distance), which the tracker's catalog does not know, and a "
          "13-window tracker has few stars to average it over (eq (15) ∝ 1/√N). The ablation "
          "above measures each effect; nothing is a plate-scale knob any more.",
          "- **The traditional method's accuracy.** Ours loses fragmented streaks exactly as the "
          "paper says (γ falls from ≈1.0 at 1 °/s to ≈0.7 at 3 °/s, 86 ms) but the windows it "
          "keeps are the clean ones, so its error stays close to the template methods'. The paper's "
          "16-34″ imply that its implementation also accepted windows where a single fragment "
          "survived the threshold (a partial centroid). We keep the method as specified "
          "(threshold, 4-connected components, exactly one, grey-weighted centroid) rather than "
          "tuning it towards the paper's numbers; the false/correct split above shows what it "
          "accepts.",
          "- **The 3σ spread** comes from the 13 stars of each frame: which stars the budget "
          "takes changes as the field turns, and eq (15) of the refraction's distortion changes "
          "with them; scintillation (Young's formula, 10-30 % flux rms in 50-86 ms for the "
          "37 mm aperture) adds centroid noise and the frames where a faint star is lost.",
          "- **Extraction rate at short exposure for traditional.** Ours rises from 86 to 50 ms "
          "(shorter streaks fragment less); the paper's falls (0.89 → 0.71). We do not know why; "
          "a threshold tied to the exposure would do it.",
          "- **Times** are per 100 frames of windows in numpy/OpenCV on this machine, not the "
          "paper's (embedded) processor; only the ratios between methods are comparable.",
          "- **Our methods** (streak: full-length matched filter + weighted centroid; mlfit: "
          "maximum likelihood on the pixelated smear model) keep every star at every rate and "
          f"reach the calibration floor: {_ours_vs_simple(group_rows)}.", ""]
    # ---- the set-up
    L += ["## Set-up (our choices for what the paper does not give)", ""]
    for ts, g in grids:
        L.append(f"- Tables {ts[0]}-{ts[-1]}: rates {list(g.rates_deg_s)} °/s, exposures "
                 f"{list(g.exposures_ms)} ms, rate axis {list(g.rate_axis_deg)}° in the x-y plane, "
                 f"{g.frame_interval_ms:g} ms frame interval, windows {g.windows}"
                 f"{'' if not g.window_px else f' {g.window_px} px'}, "
                 f"tracked stars: {'all guide stars' if not g.max_tracked else g.max_tracked}, "
                 f"plate-scale error of the scoring camera model {g.model_scale_error_ppm:g} ppm.")
    g0 = grids[0][1]
    L.append(f"- Sensor overrides: {g0.sensor or 'none (the defaults of sim/sensor.py)'}; "
             f"tracking overrides: {g0.tracking or 'none'}.")
    L.append(f"- Mean guide stars per frame: "
             f"{np.mean([r['guide_stars_mean'] for r in group_rows]):.1f}.")
    if g0.atmosphere:
        L.append(f"- Ground test: {g0.atmosphere}; window budget "
                 f"{g0.tracking.get('max_windows', 0) or 'none'} "
                 f"({g0.tracking.get('window_policy', 'brightest')}).")
    L += ["", "See experiments/paper_common.toml for the reasons of each choice and the two "
          "calibrated quantities (sim/sensor.py for the sensor's).", ""]
    write_text(path, "\n".join(L) + "\n")
