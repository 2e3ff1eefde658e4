"""The progress bar: counts, ETA, and silence when not on a terminal."""

from __future__ import annotations

import io

from starsmear.experiments.progress import Progress


def test_progress_bar_counts_and_eta():
    s = io.StringIO()
    with Progress(4, "sweep", stream=s, force=True) as p:
        for _ in range(4):
            p.advance()
    out = s.getvalue()
    assert "sweep [" in out and "4/4" in out and out.endswith("\n")
    assert "0/4" in out  # drawn at the start


def test_progress_resumed_and_quiet_off_terminal():
    s = io.StringIO()
    with Progress(10, "r", stream=s, force=True, done=6) as p:
        p.advance()
    assert "6/10" in s.getvalue() and "7/10" in s.getvalue() and "ETA" in s.getvalue()
    quiet = io.StringIO()  # StringIO is not a terminal: nothing is drawn
    with Progress(3, "r", stream=quiet) as p:
        p.advance(3)
    assert quiet.getvalue() == ""
