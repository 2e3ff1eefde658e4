"""The lost-in-space mode of the sweeps: method ``lost_in_space`` beside a window method.

Its records come from the whole frame rendered with its own randomness; the window
method's records must be those of the same grid without it (bit for bit), and the solved
frames must be scored correct against the renderer's truth.
"""

from __future__ import annotations

import dataclasses

import pytest

from starsmear.experiments.grid import Grid
from starsmear.experiments.runner import run_chunk


@pytest.mark.slow
def test_lost_in_space_mode(hipparcos):
    grid = Grid(rates_deg_s=(3.0,), exposures_ms=(50.0,), methods=("simple", "lost_in_space"),
                frames=2, seed=11)
    recs = run_chunk(dataclasses.asdict(grid), 0, 0, 2)
    lis = [r for r in recs if r["method"] == "lost_in_space"]
    simple = [r for r in recs if r["method"] == "simple"]
    assert len(lis) == 2 and len(simple) == 2
    for r in lis:
        # solved (1 of 1 "guide star"), within 3x its own stated error, arcsec-level errors
        assert r["n_guide"] == 1 and r["n_extracted"] == 1 and r["n_correct"] == 1
        assert r["cross_boresight_arcsec"] < 20 and r["roll_arcsec"] < 120
    alone = run_chunk(dataclasses.asdict(dataclasses.replace(grid, methods=("simple",))), 0, 0, 2)
    for a, b in zip(alone, simple):
        assert {k: v for k, v in a.items() if k != "time_s"} == \
            {k: v for k, v in b.items() if k != "time_s"}
