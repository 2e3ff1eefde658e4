"""Sweeps over any parameter: extra grid axes (``vary``) from the command line and TOML."""

from __future__ import annotations

import csv
import re

import pytest

from starsmear.core.errors import StarsmearError
from starsmear.experiments.grid import Grid
from starsmear.experiments.plots import extra_axes

BASE = dict(rates_deg_s=(1.0, 3.0), exposures_ms=(50.0,), methods=("simple",), frames=2)


def test_a_grid_without_extra_axes_keeps_its_conditions_and_seeds():
    g = Grid(**BASE)
    # the key seeds the frames: it must read as it always did (hand-written here)
    assert [c.key for c in g.conditions()] == ["rate=1,exp=50,axis=30", "rate=3,exp=50,axis=30"]
    assert g.for_condition(g.conditions()[0]) is g


def test_extra_axes_are_a_product_and_set_what_they_name():
    g = Grid(**BASE, vary={"read_noise_e": [10, 60], "max_tracked": [8],
                           "gyro_noise_rad_s": [0.0, 1e-4]})
    conds = g.conditions()
    assert len(conds) == 2 * 2 * 1 * 2
    c = conds[-1]
    assert dict(c.params) == {"read_noise_e": 60, "max_tracked": 8, "gyro_noise_rad_s": 1e-4}
    sub = g.for_condition(c)
    assert sub.make_sensor().read_noise_e == 60 and sub.max_tracked == 8
    assert sub.tracking_config().gyro_noise_rad_s == 1e-4 and not sub.vary
    assert len({cc.key for cc in conds}) == len(conds)  # every cell its own seed
    assert g.fingerprint() != Grid(**BASE, vary={"read_noise_e": [10, 61]}).fingerprint()


@pytest.mark.parametrize("vary, message", [
    ({"read_nois_e": [1]}, "unknown parameter 'read_nois_e' (did you mean 'read_noise_e'?)"),
    ({"read_noise_e": ["x"]}, "read_noise_e"),
    ({"gyro_noise_rad_s": [-1.0]}, "gyro_noise_rad_s"),
    ({"max_tracked": [1.5]}, "max_tracked"),
    ({"read_noise_e": []}, "no values"),
    ({"read_noise_e": [5, 5]}, "repeated"),
])
def test_unknown_or_ill_typed_parameters_are_named(vary, message):
    with pytest.raises(StarsmearError, match=re.escape(message)):
        Grid(**BASE, vary=vary)


def test_sweep_with_vary_from_the_command_line(tmp_path, run_cli):
    out = tmp_path / "v.csv"
    code, _, err = run_cli("sweep", "--rates", "1", "--exposures-ms", "50", "--methods", "mlfit",
                           "--frames", "2", "--workers", "1", "--no-progress",
                           "--vary", "read_noise_e=5,300", "-o", out)
    assert code == 0, err
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0])[:5] == ["angular_rate_deg_s", "exposure_ms", "rate_axis_deg",
                                 "read_noise_e", "method"]
    assert [r["read_noise_e"] for r in rows] == ["5", "300"]
    # 60x the read noise: the centroids, and so eq (15), get worse
    assert float(rows[1]["err_mean_arcsec"]) > 1.5 * float(rows[0]["err_mean_arcsec"])
    assert extra_axes(rows) == ["read_noise_e"]
    code, _, err = run_cli("plot", out, "-o", tmp_path / "v.png")
    assert code == 0 and (tmp_path / "v.png").stat().st_size > 10_000, err


@pytest.mark.parametrize("arg, message", [
    ("read_noise_e", "--vary needs NAME=V1,V2"),
    ("=1,2", "--vary needs NAME=V1,V2"),
    ("bogus_field=1,2", "unknown parameter 'bogus_field'"),
    ("full_well_e=lots", "full_well_e"),
])
def test_bad_vary_is_one_line(tmp_path, run_cli, arg, message):
    out = tmp_path / "v.csv"
    code, _, err = run_cli("sweep", "--rates", "1", "--exposures-ms", "50", "--methods",
                           "simple", "--frames", "2", "--workers", "1", "--vary", arg, "-o", out)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists() and not (tmp_path / "v.csv.parts").exists()


def test_vary_from_a_grid_toml(tmp_path, run_cli):
    grid = tmp_path / "g.toml"
    grid.write_text('rates_deg_s = [1]\nexposures_ms = [50]\nmethods = ["simple"]\nframes = 2\n'
                    "[vary]\nmax_tracked = [4, 12]\n")
    out = tmp_path / "g.csv"
    code, _, err = run_cli("sweep", "--grid", grid, "--workers", "1", "--no-progress", "-o", out)
    assert code == 0, err
    rows = list(csv.DictReader(out.open()))
    assert [r["max_tracked"] for r in rows] == ["4", "12"]
    assert [float(r["guide_stars_mean"]) <= int(r["max_tracked"]) for r in rows] == [True, True]
