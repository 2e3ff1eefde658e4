"""Maneuvers from a file (sim.motion): the smear follows the profile, checked against the
analytic integral of a constant angular acceleration; header and index record the file;
bad files are refused in one line."""

import hashlib
import subprocess
import sys

import numpy as np
import pytest
from astropy.io import fits
from scipy.spatial.transform import Rotation

from starsmear.catalog.load import load_catalog
from starsmear.cli.main import main
from starsmear.sim.motion import ProfileMotion, parse_motion, sequence_motion
from starsmear.sim.render import render
from starsmear.sim.scene import Scene, scene_sequence
from starsmear.sim.sensor import Sensor

ALPHA_DEG = 20.0  # deg/s^2 about the sensor x axis, from rest
SLEW = f"""rate_deg_s = [0, 0, 0]
[[segment]]
duration_s = 2.0
accel_deg_s2 = [{ALPHA_DEG}, 0, 0]
"""
T, INTERVAL = 0.05, 0.1


def _theta(tau):
    """Angle turned from profile time 0: alpha tau^2 / 2 (rad)."""
    return 0.5 * np.radians(ALPHA_DEG) * np.asarray(tau) ** 2


def _pinhole(sensor, s):
    f = sensor.focal_length_px
    return sensor.cx_px + f * s[..., 0] / s[..., 2], sensor.cy_px + f * s[..., 1] / s[..., 2]


def _rx(angle):
    """ICRS -> sensor attitude change of a rotation about sensor x by ``angle``: s' = R s."""
    return Rotation.from_rotvec(np.multiply.outer(angle, [-1.0, 0.0, 0.0])).as_matrix()


def test_accelerating_slew_streaks_follow_the_analytic_integral():
    sensor = Sensor()  # no distortion, no rolling shutter: the pinhole model below is exact
    assert sensor.k1 == 0 and sensor.row_readout_us == 0
    prof = parse_motion(SLEW.encode(), "slew.toml")
    motion = sequence_motion(prof, sensor, T)
    frames = 6
    scenes = scene_sequence(0.7, 0.3, 0.1, sensor=sensor, exposure_s=T, frames=frames,
                            interval_s=INTERVAL, motion=motion, catalog=load_catalog(),
                            max_vmag=6.5)
    C0 = scenes[0].attitude
    lengths = []
    for k, sc in enumerate(scenes):
        tau = T / 2 + k * INTERVAL  # profile time of frame k's mid-exposure
        # attitude: a rotation about a fixed axis, exactly R_x(theta(tau) - theta(T/2))
        assert np.abs(sc.attitude - _rx(_theta(tau) - _theta(T / 2)) @ C0).max() < 1e-9
        assert sc.motion.rate_rad_s == pytest.approx([np.radians(ALPHA_DEG) * tau, 0, 0],
                                                     abs=1e-12)
        fr = render(sc, sensor, rng=0, ideal=True)
        tr = fr.truth[np.abs(fr.truth["X"] - 511.5) < 400]
        s_mid = sc.stars.u_icrs[np.searchsorted(sc.stars.ids, tr["HIP"])] @ sc.attitude.T
        for col_x, col_y, dt in (("X_START", "Y_START", -T / 2), ("X_END", "Y_END", T / 2)):
            s = s_mid @ _rx(_theta(tau + dt) - _theta(tau)).T
            x, y = _pinhole(sensor, s)
            assert np.abs(tr[col_x] - x).max() < 1e-6 and np.abs(tr[col_y] - y).max() < 1e-6
        # path length: the analytic path sampled finely
        ts = np.linspace(-T / 2, T / 2, 4001)
        R = _rx(_theta(tau + ts) - _theta(tau))
        x, y = _pinhole(sensor, np.einsum("tij,nj->nti", R, s_mid))
        exact = np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)).sum(axis=1)
        assert tr["LENGTH_PX"] == pytest.approx(exact, rel=1e-4)
        lengths.append(np.median(tr["LENGTH_PX"]))
    # streaks lengthen as the rate builds: ~ f * alpha * tau_k * T near the boresight
    f = sensor.focal_length_px
    expect = [f * np.radians(ALPHA_DEG) * (T / 2 + k * INTERVAL) * T for k in range(frames)]
    assert lengths == pytest.approx(expect, rel=0.02)


def test_rendered_streak_second_moment_matches_the_integral():
    """The pixels themselves: a lone star's spread along the slew is the variance of
    f * theta(t) over the exposure (uniform t), plus the spot's sigma^2 + 1/12."""
    sensor = Sensor(background_e_per_px_per_s=0.0, dark_current_e_per_s=0.0)
    prof = parse_motion(SLEW.encode(), "slew.toml")
    alpha = np.radians(ALPHA_DEG)
    f = sensor.focal_length_px
    for k in (1, 4):
        m = sequence_motion(prof, sensor, T).shifted(k * INTERVAL)
        w = alpha * m.offset_s
        sc = Scene.from_pixels([511.5], [511.5], sensor=sensor, exposure_s=T,
                               flux_e_per_s=[1e6], motion=m)
        img = render(sc, sensor, rng=0, ideal=True).pixels.astype(float)
        prof_y = img.sum(axis=1)
        y = np.arange(len(prof_y))
        mean = (prof_y * y).sum() / prof_y.sum()
        var = (prof_y * (y - mean) ** 2).sum() / prof_y.sum()
        var_theta = w ** 2 * T ** 2 / 12 + alpha ** 2 * T ** 4 / 720
        expect = f ** 2 * var_theta + sensor.psf_sigma_px ** 2 + 1 / 12
        assert var == pytest.approx(expect, rel=0.01)


def test_psd_jitter_carries_the_variance_of_the_psd():
    """Parseval: the sinusoids' variance sum A^2 / 2 equals the PSD integrated over its bins."""
    text = SLEW + """[jitter_psd]
freq_hz = [1, 2, 3, 4, 5]
psd_arcsec2_hz = [4, 4, 4, 4, 4]
seed = 3
"""
    prof = parse_motion(text.encode(), "j.toml")
    var = 0.5 * (prof.jitter_amp_rad ** 2).sum(axis=0) / np.radians(1 / 3600) ** 2
    assert var == pytest.approx([4.0 * 5.0] * 3, rel=1e-12)  # 5 bins of 1 Hz at 4 arcsec^2/Hz
    t = np.linspace(0, 1, 2001)
    w = prof.omega(t) - prof.linear(t)
    # the angle is the integral of the rate: its numerical integral has the same variance
    ang = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None],
                                                   axis=0)])
    assert np.var(ang, axis=0) / np.radians(1 / 3600) ** 2 == pytest.approx([20.0] * 3, rel=0.25)


def test_header_and_index_record_the_file(tmp_path):
    mfile = tmp_path / "slew.toml"
    mfile.write_text(SLEW)
    out = tmp_path / "seq.fits"
    assert main(["render", "--ra", "40", "--dec", "10", "--motion", str(mfile), "--frames", "3",
                 "--frame-interval-ms", "100", "--exposure-ms", "50", "--seed", "2",
                 "-o", str(out)]) == 0
    digest = hashlib.sha256(SLEW.encode()).hexdigest()[:16]
    lines = (tmp_path / "seq_frames.csv").read_text().splitlines()
    head = lines[0].split(",")
    for k in range(3):
        with fits.open(tmp_path / f"seq_{k:04d}.fits") as h:
            hdr = h[0].header
            assert hdr["MOTFILE"] == "slew.toml" and hdr["MOTSHA"] == digest
            tau = T / 2 + k * INTERVAL
            assert hdr["MOTTIME"] == pytest.approx(tau)
            assert hdr["RATE_X"] == pytest.approx(ALPHA_DEG * tau, abs=1e-9)
            row = dict(zip(head, lines[1 + k].split(",")))
            assert row["motion_file"] == "slew.toml" and row["motion_sha256"] == digest
            assert float(row["rate_x_deg_s"]) == pytest.approx(ALPHA_DEG * tau, abs=1e-9)
            assert int(row["stars"]) == len(h["TRUTH"].data)


BAD = {
    "nonmono.csv": ("t_s,wx_deg_s,wy_deg_s,wz_deg_s\n0,0,0,0\n0.2,1,0,0\n0.1,2,0,0\n",
                    "not increasing"),
    "gap.csv": ("t_s,wx_deg_s,wy_deg_s,wz_deg_s\n0,0,0,0\n0.01,1,0,0\n0.02,1,0,0\n1.0,1,0,0\n",
                "gap"),
    "nan.csv": ("t_s,wx_deg_s,wy_deg_s,wz_deg_s\n0,0,0,0\n0.5,nan,0,0\n1,0,0,0\n", "finite"),
    "column.csv": ("t_s,wx_deg_s,wy_deg_s,wz_deg_s,wq\n0,0,0,0,0\n1,0,0,0,0\n", "unknown column"),
    "key.toml": (SLEW + "spin = 3\n", "unknown key"),
    "segkey.toml": ("[[segment]]\nduration_s = 1\naccel_deg_s2 = [1, 0, 0]\njerk = 2\n",
                    "unknown key"),
    "seggap.toml": ("[[segment]]\nduration_s = 1\n[[segment]]\nt_start_s = 1.5\nt_end_s = 3\n",
                    "gap"),
    "short.toml": ("[[segment]]\nduration_s = 0.2\naccel_deg_s2 = [1, 0, 0]\n", "covers 0 to 0.2"),
    "nanseg.toml": ("[[segment]]\nduration_s = nan\n", "finite"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_motion_files_one_line_exit_2_no_file(tmp_path, name):
    text, words = BAD[name]
    (tmp_path / name).write_text(text)
    out = tmp_path / "f.fits"
    r = subprocess.run([sys.executable, "-m", "starsmear", "render", "--ra", "1", "--dec", "2",
                        "--motion", str(tmp_path / name), "--frames", "5", "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("starsmear: error:") and words in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_sweep_grid_takes_the_file_and_checks_its_length(tmp_path):
    from starsmear.experiments.grid import Grid, load_grid

    (tmp_path / "slew.toml").write_text(SLEW)
    (tmp_path / "g.toml").write_text('rates_deg_s = [0]\nexposures_ms = [50]\n'
                                     'methods = ["simple"]\nframes = 5\nmotion = "slew.toml"\n')
    g = load_grid(tmp_path / "g.toml")
    assert g.motion_text == SLEW
    plain = Grid(rates_deg_s=[0], exposures_ms=[50], methods=["simple"], frames=5)
    assert g.fingerprint() != plain.fingerprint()
    m = g.frame_motion(g.conditions()[0], g.make_sensor())
    assert isinstance(m, ProfileMotion)
    assert m.shifted(0.3).rate_rad_s == pytest.approx([np.radians(ALPHA_DEG) * 0.325, 0, 0])
    with pytest.raises(Exception, match="covers 0 to 2"):
        Grid(rates_deg_s=[0], exposures_ms=[50], methods=["simple"], frames=50,
             motion=str(tmp_path / "slew.toml"))


def test_attitude_series_gives_the_rates_that_join_its_samples():
    """An accelerating slew given as attitudes (quaternions at 1 ms): the rate between two
    samples turns one into the next, so the integrated attitude meets every sample."""
    from starsmear.sim.attitude import attitude_from_radec_roll, propagate

    C0 = attitude_from_radec_roll(0.3, -0.4, 1.1)
    t = np.arange(0, 0.301, 0.001)
    C = np.einsum("nij,jk->nik", _rx(_theta(t)), C0)
    xyzw = Rotation.from_matrix(C).as_quat()
    rows = "".join(",".join(repr(float(v)) for v in (ti, q[3], q[0], q[1], q[2])) + "\n"
                   for ti, q in zip(t, xyzw))
    prof = parse_motion(("t_s,qw,qx,qy,qz\n" + rows).encode(), "att.csv")
    # a rotation about a fixed axis: the rate over [t_i, t_i+1] is alpha times its midpoint
    mid = 0.5 * (t[1:] + t[:-1])
    assert prof.w0[:, 0] == pytest.approx(np.radians(ALPHA_DEG) * mid, rel=1e-9, abs=1e-12)
    assert np.abs(prof.w0[:, 1:]).max() < 1e-12
    m = ProfileMotion(prof, 0.0)
    got = propagate(C0, m, t[[50, 173, 300]], max_step_s=1e-4)
    assert np.abs(got - C[[50, 173, 300]]).max() < 1e-9
    bad = "t_s,qw,qx,qy,qz\n0,1,0,0,0\n0.1,0.9,0,0,0\n"
    with pytest.raises(Exception, match="not a unit quaternion"):
        parse_motion(bad.encode(), "bad.csv")


def test_profile_frame_header_is_what_astropy_writes(tmp_path):
    from starsmear.sim.fitsio import read_frame, write_fits, write_fits_astropy

    sensor = Sensor()
    prof = parse_motion(SLEW.encode(), "slew.toml")
    m = sequence_motion(prof, sensor, T).shifted(0.2)
    sc = Scene.from_pixels([300.0, 700.0], [400.0, 600.0], sensor=sensor, exposure_s=T,
                           flux_e_per_s=[1e5, 2e5], motion=m)
    fr = render(sc, sensor, rng=1)
    write_fits(fr, tmp_path / "a.fits")
    write_fits_astropy(fr, tmp_path / "b.fits")
    assert (tmp_path / "a.fits").read_bytes() == (tmp_path / "b.fits").read_bytes()
    back = read_frame(tmp_path / "a.fits")  # the rate and acceleration at mid-exposure
    assert back.motion.rate_rad_s == pytest.approx(m.rate_rad_s, abs=1e-12)
    assert back.motion.accel_rad_s2 == pytest.approx([np.radians(ALPHA_DEG), 0, 0])
