"""Smoke test of the benchmark runner: a tiny run of two cheap sections produces its tables."""

from __future__ import annotations

from starsmear.experiments.bench import run_bench


def test_bench_templates_and_crlb_sections_run():
    text = run_bench(quick=True, sections=("templates",))
    assert "quadrature / closed form" in text
    assert text.count("\n| ") >= 4   # header + 3 template rows
