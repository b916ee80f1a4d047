"""``electroloc simulate``: eq. (8), the pose, the measurements, the files.

Reference values are derived here independently of the code: the closed
form of eq. (8) for constant inputs, eqs. (6) and (7) written out in numpy,
the free current ``I_0 = 2 pi gamma R (1 + R/L) e`` and the distance from a
point to a line.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from conftest import PAPER_SCENARIOS, SCENARIOS
from electroloc.cli import main
from electroloc.motion import closed_form_constant, integrate
from electroloc.scenario import Inputs, Signal, load_scenario
from electroloc.simulate import measurements_table, simulate, trajectory_table

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def shipped(name: str) -> dict:
    return yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text(encoding="utf-8"))


def write(folder: Path, data: dict, name: str = "scenario.yaml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def cli(*args: str):
    return CliRunner().invoke(main, list(map(str, args)))


def constant_inputs(V: float, psi_dot: float) -> Inputs:
    return Inputs(Signal("constant", value=V), Signal("constant", value=psi_dot))


@pytest.fixture(scope="module")
def paper_sims():
    """The three paper scenarios, simulated once."""
    return {name: simulate(load_scenario(SCENARIOS / f"{name}.yaml")) for name in PAPER_SCENARIOS}


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    """``electroloc simulate`` on the three paper scenarios, written once."""
    out = tmp_path_factory.mktemp("paper") / "results"
    result = cli("simulate", *(SCENARIOS / f"{n}.yaml" for n in PAPER_SCENARIOS), "--out", out)
    assert result.exit_code == 0, result.output
    return out, result


# ----------------------------------------------------------------- eq. (8)
def exact(t, d0, alpha0, V, w):
    """Eq. (8) solved by hand: alpha = alpha0 + w t, d = d0 - int V cos(alpha)."""
    alpha = alpha0 + w * t
    if w == 0:
        return d0 - V * np.cos(alpha0) * t, alpha
    return d0 - V / w * (np.sin(alpha) - np.sin(alpha0)), alpha


@pytest.mark.parametrize("d0,alpha0,V,w", [(4.0, 0.0, 1.0, 0.0), (3.0, 1.3, 0.7, 0.0), (5.0, 0.4, 1.0, 0.3),
                                           (6.0, -0.8, 1.2, -0.45)])
def test_rk4_matches_closed_form_for_constant_inputs(d0, alpha0, V, w):
    t = np.arange(1001) * 0.01
    tr = integrate(constant_inputs(V, w), t, d0, alpha0)
    d_ref, a_ref = exact(t, d0, alpha0, V, w)
    np.testing.assert_allclose(tr.alpha, a_ref, rtol=0, atol=1e-12)
    # RK4's global error is O(dt^4): ~1e-10 m here.
    np.testing.assert_allclose(tr.d, d_ref, rtol=0, atol=1e-9)
    d_cf, a_cf = closed_form_constant(t, d0, alpha0, V, w)
    np.testing.assert_allclose(d_cf, d_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a_cf, a_ref, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(tr.V, V)
    np.testing.assert_array_equal(tr.psi_dot, w)


def test_rk4_is_fourth_order():
    """Halving dt divides the error at t = 10 s by about 2^4 = 16."""
    d0, alpha0, V, w = 5.0, 0.2, 1.0, 0.8
    errors = []
    for dt in (0.4, 0.2, 0.1):
        t = np.arange(int(round(10 / dt)) + 1) * dt
        tr = integrate(constant_inputs(V, w), t, d0, alpha0)
        errors.append(abs(tr.d[-1] - exact(t, d0, alpha0, V, w)[0][-1]))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(13 < r < 19 for r in ratios), (errors, ratios)


def test_pose_follows_the_heading_for_constant_yaw_rate():
    """x = x0 + V/w (sin psi - sin psi0), y = y0 - V/w (cos psi - cos psi0)."""
    t = np.arange(801) * 0.01
    x0, y0, psi0, V, w = 1.0, -2.0, 0.7, 0.9, 0.35
    tr = integrate(constant_inputs(V, w), t, 6.0, 0.2, (x0, y0, psi0))
    psi = psi0 + w * t
    np.testing.assert_allclose(tr.psi, psi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.x, x0 + V / w * (np.sin(psi) - np.sin(psi0)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(tr.y, y0 - V / w * (np.cos(psi) - np.cos(psi0)), rtol=0, atol=1e-9)


def distance_to_wall(tr) -> np.ndarray:
    """Signed distance from the pose to the wall line, along the normal towards it."""
    px, py = tr.wall_point
    return (px - tr.x) * math.cos(tr.wall_normal) + (py - tr.y) * math.sin(tr.wall_normal)


@pytest.mark.parametrize("w", [0.0, 0.25, -0.6])
def test_pose_is_consistent_with_d(w):
    t = np.arange(601) * 0.01
    tr = integrate(constant_inputs(1.0, w), t, 5.0, 0.9, (2.0, 3.0, -1.1))
    np.testing.assert_allclose(distance_to_wall(tr), tr.d, rtol=0, atol=1e-9)
    # The wall's normal is psi - alpha for all time (alpha_dot = psi_dot).
    np.testing.assert_allclose(tr.psi - tr.alpha, tr.wall_normal, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_paper_poses_keep_the_wall_on_y_0(paper_sims, name):
    tr = paper_sims[name].trajectory
    np.testing.assert_allclose(distance_to_wall(tr), tr.d, rtol=0, atol=1e-9)
    # The scenarios put the wall on the line y = 0 with the robot above it.
    assert tr.wall_normal == pytest.approx(-math.pi / 2, abs=1e-12)
    np.testing.assert_allclose(tr.y, tr.d, rtol=0, atol=1e-9)


def test_straight_runs_have_linear_d(paper_sims):
    tr = paper_sims["perpendicular"].trajectory
    np.testing.assert_allclose(tr.d, 4.0 - tr.t, rtol=0, atol=1e-12)
    tr = paper_sims["diagonal"].trajectory
    np.testing.assert_allclose(tr.d, 2.97 - math.cos(math.radians(80)) * tr.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.alpha, math.radians(80), rtol=0, atol=1e-15)


@pytest.mark.slow
def test_closed_form_through_the_cli(tmp_path):
    """A scenario with psi_dot = 0.2 rad/s: trajectory.csv against the closed form."""
    data = shipped("perpendicular")
    data["state"] = {"d": 4.0, "alpha": 0.3}
    data["pose"] = {"x": 0.5, "y": 4.0, "psi": 0.3 - math.pi / 2}
    data["inputs"] = {"V": 1.0, "psi_dot": 0.2}
    path = write(tmp_path / "in", data)
    assert cli("simulate", path, "--out", tmp_path / "out").exit_code == 0
    tr = pd.read_csv(tmp_path / "out" / "perpendicular" / "trajectory.csv")
    assert list(tr.columns) == ["t", "x", "y", "psi", "d", "alpha", "V", "psi_dot"]
    np.testing.assert_allclose(tr["t"], np.arange(341) * 0.01, rtol=0, atol=1e-12)
    d_ref, a_ref = exact(tr["t"].to_numpy(), 4.0, 0.3, 1.0, 0.2)
    np.testing.assert_allclose(tr["d"], d_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tr["alpha"], a_ref, rtol=0, atol=1e-11)
    np.testing.assert_allclose(tr["y"], tr["d"], rtol=0, atol=1e-9)  # wall along y = 0


# ------------------------------------------------------------ measurements
def eq6(d, alpha, gamma=0.01, e=1.0, R=0.05, L=1.0):
    wall = 2 * d / (4 * d**2 - L**2 * np.cos(alpha) ** 2) - 1 / np.sqrt(4 * d**2 + L**2 * np.sin(alpha) ** 2)
    return 2 * np.pi * gamma * R * e * ((1 + R / L) - R * wall)


def eq7(d, alpha, near, gamma=0.01, e=1.0, R=0.05, L=1.0):
    c, s = np.cos(alpha), np.sin(alpha)
    bracket = 1 / (2 * d - near * L * c) ** 2 - (2 * d + near * L * c) / (4 * d**2 + L**2 * s**2) ** 1.5
    return -3 * gamma * R**3 * np.pi * e * s * bracket


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_every_channel_of_every_sensor(paper_sims, name):
    sim = paper_sims[name]
    tr = sim.trajectory
    assert set(sim.measurements) == {"two-spheres", "four-hemispheres"}
    two, four = sim.measurements["two-spheres"], sim.measurements["four-hemispheres"]
    assert two.channels == ("I",) and four.channels == ("I", "dI_front", "dI_rear")
    assert two.clean.shape == (len(tr.t), 1) and four.noisy.shape == (len(tr.t), 3)
    np.testing.assert_allclose(two.clean[:, 0], eq6(tr.d, tr.alpha), rtol=1e-12)
    np.testing.assert_allclose(four.clean[:, 0], eq6(tr.d, tr.alpha), rtol=1e-12)
    np.testing.assert_allclose(four.clean[:, 1], eq7(tr.d, tr.alpha, +1), rtol=1e-10, atol=1e-22)
    np.testing.assert_allclose(four.clean[:, 2], eq7(tr.d, tr.alpha, -1), rtol=1e-10, atol=1e-22)


@pytest.mark.parametrize("name,paper_time", [("perpendicular", 2.0), ("diagonal", 8.3), ("slalom", 4.0)])
def test_detection_times_near_the_paper(paper_sims, name, paper_time):
    """|I - I_0| / I_0 first exceeds 8e-4 within 0.15 s of the paper's detection time."""
    sim = paper_sims[name]
    I0 = 2 * math.pi * 0.01 * 0.05 * (1 + 0.05 / 1.0) * 1.0
    rel = np.abs(sim.measurements["two-spheres"].clean[:, 0] - I0) / I0
    above = np.flatnonzero(rel > 8e-4)
    assert above.size
    if name != "slalom":  # a straight approach stays above the threshold once it crosses it
        assert above[-1] == len(rel) - 1 and np.all(np.diff(above) == 1)
    t_detect = sim.trajectory.t[above[0]]
    assert abs(t_detect - paper_time) <= 0.15, t_detect


def test_noise_std_matches_sigma(tmp_path):
    """std(noisy - clean) per channel equals the scenario's sigma, within sampling error."""
    data = shipped("diagonal")
    data["noise"] = {"I": 2.0e-8, "dI_front": 5.0e-9, "dI_rear": 0.0}
    data["observers"][1]["R"] = [4e-16, 2.5e-17, 1e-18]  # dI_rear's noise is 0, so R must be given
    data["duration"] = 10.0  # 1001 samples, inside the domain
    path = write(tmp_path / "in", data)
    assert cli("simulate", path, "--out", tmp_path / "out").exit_code == 0
    folder = tmp_path / "out" / "diagonal"
    four = pd.read_csv(folder / "measurements-four-hemispheres.csv")
    two = pd.read_csv(folder / "measurements-two-spheres.csv")
    assert list(four.columns) == ["t", "I", "dI_front", "dI_rear", "I_clean", "dI_front_clean", "dI_rear_clean"]
    n = len(four)
    assert n == 1001
    for frame, channel, sigma in ((four, "I", 2e-8), (four, "dI_front", 5e-9), (two, "I", 2e-8)):
        noise = (frame[channel] - frame[f"{channel}_clean"]).to_numpy()
        # The sample std of n normals has relative standard error 1/sqrt(2n) (2.2 % here): allow 5 of them.
        assert abs(noise.std(ddof=1) / sigma - 1) < 5 / math.sqrt(2 * n), (channel, noise.std(ddof=1))
        assert abs(noise.mean()) < 5 * sigma / math.sqrt(n)
    np.testing.assert_array_equal(four["dI_rear"], four["dI_rear_clean"])
    # Each sensor and each channel has its own stream: no correlation between them.
    n_two = (two["I"] - two["I_clean"]).to_numpy()
    n_four = (four["I"] - four["I_clean"]).to_numpy()
    n_front = (four["dI_front"] - four["dI_front_clean"]).to_numpy()
    assert abs(np.corrcoef(n_two, n_four)[0, 1]) < 5 / math.sqrt(n)
    assert abs(np.corrcoef(n_four, n_front)[0, 1]) < 5 / math.sqrt(n)


# ------------------------------------------------------------------ outputs
@pytest.mark.slow
def test_output_layout(paper_out, paper_sims):
    out, result = paper_out
    assert sorted(p.name for p in out.iterdir()) == [".electroloc-output", "diagonal", "paths.png", "perpendicular",
                                                     "run.json", "slalom"]
    for name in PAPER_SCENARIOS:
        folder = out / name
        assert sorted(p.name for p in folder.iterdir()) == [
            "log-four-hemispheres.csv", "log-two-spheres.csv", "measurements-four-hemispheres.csv",
            "measurements-two-spheres.csv", "path.png", "trajectory.csv",
        ]
        # The log holds what the robot records: measured inputs, noisy channels, and the truth.
        log = pd.read_csv(folder / "log-four-hemispheres.csv", comment="#")
        assert list(log.columns) == ["t", "V", "psi_dot", "I", "dI_front", "dI_rear", "d", "alpha"]
        first = (folder / "log-four-hemispheres.csv").read_text().splitlines()[0]
        assert first.startswith("# electroloc log v1 sensor=four-hemispheres truth_model=four-hemispheres ")
        tr = pd.read_csv(folder / "trajectory.csv")
        assert list(tr.columns) == ["t", "x", "y", "psi", "d", "alpha", "V", "psi_dot"]
        sim = paper_sims[name]
        assert len(tr) == sim.scenario.n_steps + 1
        np.testing.assert_allclose(tr["d"], sim.trajectory.d, rtol=1e-11, atol=1e-12)
        two = pd.read_csv(folder / "measurements-two-spheres.csv")
        assert list(two.columns) == ["t", "I", "I_clean"]
        np.testing.assert_allclose(two["I_clean"], eq6(tr["d"], tr["alpha"]), rtol=1e-10)
        assert (folder / "path.png").read_bytes()[:8] == PNG_MAGIC
    assert (out / "paths.png").read_bytes()[:8] == PNG_MAGIC
    assert "simulated perpendicular: 341 samples, sensors two-spheres, four-hemispheres" in result.stderr
    # No staging folders left beside the output.
    assert [p.name for p in out.parent.iterdir()] == ["results"]


@pytest.mark.slow
def test_same_seed_gives_byte_identical_csvs(tmp_path):
    path = SCENARIOS / "slalom.yaml"
    for run in ("a", "b"):
        assert cli("simulate", path, "--out", tmp_path / run).exit_code == 0
    for csv in ("trajectory.csv", "measurements-two-spheres.csv", "measurements-four-hemispheres.csv"):
        a = (tmp_path / "a" / "slalom" / csv).read_bytes()
        b = (tmp_path / "b" / "slalom" / csv).read_bytes()
        assert a == b and len(a) > 10_000, csv


@pytest.mark.slow
def test_another_seed_changes_only_the_noise(tmp_path):
    data = shipped("perpendicular")
    data["seed"] = 99
    assert cli("simulate", write(tmp_path / "in", data), "--out", tmp_path / "b").exit_code == 0
    assert cli("simulate", SCENARIOS / "perpendicular.yaml", "--out", tmp_path / "a").exit_code == 0
    a = pd.read_csv(tmp_path / "a" / "perpendicular" / "measurements-two-spheres.csv")
    b = pd.read_csv(tmp_path / "b" / "perpendicular" / "measurements-two-spheres.csv")
    np.testing.assert_array_equal(a["I_clean"], b["I_clean"])
    assert (a["I"] != b["I"]).mean() > 0.99


def leaving_domain(tmp_path: Path) -> Path:
    # Straight at the wall from d = 4 m for 3.6 s: the head sphere (L/2 + R = 0.55 m
    # from the centre) touches the wall at d = 0.55 m, that is t = 3.45 s.
    data = shipped("perpendicular")
    data["duration"] = 3.6
    return write(tmp_path / "in", data, "crash.yaml")


def test_leaving_the_domain_stops_with_the_time(tmp_path):
    path = leaving_domain(tmp_path)
    result = cli("simulate", path, "--out", tmp_path / "out")
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1
    match = re.search(r"leaves the validity domain of '([\w-]+)' at t = ([0-9.]+) s", lines[0])
    assert match, lines[0]
    assert lines[0].startswith(f"electroloc: error: {path}: ")
    assert abs(float(match.group(2)) - 3.45) <= 0.01 + 1e-9
    assert "radius (0.05 m)" in lines[0]
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["in"]


@pytest.mark.slow
def test_failed_run_keeps_the_earlier_result(tmp_path):
    out = tmp_path / "out"
    assert cli("simulate", SCENARIOS / "perpendicular.yaml", "--out", out).exit_code == 0
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    result = cli("simulate", SCENARIOS / "diagonal.yaml", leaving_domain(tmp_path), "--out", out, "--force")
    assert result.exit_code == 2
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out"]


@pytest.mark.slow
def test_non_empty_out_needs_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    result = cli("simulate", SCENARIOS / "perpendicular.yaml", "--out", out)
    assert result.exit_code == 2
    assert result.stderr.strip() == (f"electroloc: error: {out}: folder exists and is not empty; "
                                     "pass --force to replace it")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    # --force replaces only a folder electroloc wrote: not this one.
    result = cli("simulate", SCENARIOS / "perpendicular.yaml", "--out", out, "--force")
    assert result.exit_code == 2
    assert result.stderr.strip() == (f"electroloc: error: {out}: folder is not empty and was not written by electroloc "
                                     "(no .electroloc-output in it); refusing to replace it even with --force")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    # An earlier result is replaced.
    out2 = tmp_path / "out2"
    assert cli("simulate", SCENARIOS / "diagonal.yaml", "--out", out2).exit_code == 0
    result = cli("simulate", SCENARIOS / "perpendicular.yaml", "--out", out2, "--force")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out2.iterdir()) == [".electroloc-output", "paths.png", "perpendicular", "run.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "out2"]


@pytest.mark.slow
def test_empty_out_is_used(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    assert cli("simulate", SCENARIOS / "perpendicular.yaml", "--out", out).exit_code == 0
    assert (out / "perpendicular" / "trajectory.csv").is_file()


def test_out_that_is_a_file_is_refused(tmp_path):
    out = tmp_path / "out"
    out.write_text("x", encoding="utf-8")
    result = cli("simulate", SCENARIOS / "perpendicular.yaml", "--out", out, "--force")
    assert result.exit_code == 2
    assert out.read_text(encoding="utf-8") == "x"


def test_sensors_command_lists_both_plugins():
    result = cli("sensors")
    assert result.exit_code == 0
    assert re.search(r"^two-spheres  \(electroloc-two-spheres [0-9.]+\)$", result.output, re.M)
    assert re.search(r"^four-hemispheres  \(electroloc-four-hemispheres [0-9.]+\)$", result.output, re.M)
    assert "    channels: I, dI_front, dI_rear" in result.output


# -------------------------------------------------------------------- plots
def path_line(ax, tr):
    """The one line of ``ax`` that has a point per sample: the path of the centre."""
    lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == len(tr.t)]
    assert len(lines) == 1
    return lines[0]


def test_path_figure(paper_sims):
    from electroloc import plotting

    sim = paper_sims["slalom"]
    tr = sim.trajectory
    fig = plotting.path_figure(sim)
    try:
        assert len(fig.axes) == 1
        ax = fig.axes[0]
        line = path_line(ax, tr)
        np.testing.assert_array_equal(line.get_xdata(), tr.x)
        np.testing.assert_array_equal(line.get_ydata(), tr.y)
        # The wall is drawn first, on y = 0, and spans the path.
        wall = ax.get_lines()[0]
        np.testing.assert_allclose(wall.get_ydata(), 0.0, atol=1e-12)
        assert min(wall.get_xdata()) < tr.x.min() and max(wall.get_xdata()) > tr.x.max()
        # First and last poses drawn thick: the axis from tail to head, L = 1 m long.
        thick = [ln for ln in ax.get_lines() if ln.get_linewidth() == 3.0]
        assert len(thick) == 2
        for ln, k in zip(thick, (0, -1)):
            xs, ys = ln.get_xdata(), ln.get_ydata()
            assert math.hypot(xs[1] - xs[0], ys[1] - ys[0]) == pytest.approx(1.0)
            assert (xs[1], ys[1]) == pytest.approx((tr.x[k] + 0.5 * math.cos(tr.psi[k]),
                                                    tr.y[k] + 0.5 * math.sin(tr.psi[k])))
        circles = [p for p in ax.patches if hasattr(p, "get_radius")]
        assert len(circles) == 4 and all(c.get_radius() == 0.05 for c in circles)
        assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
        assert ax.get_title() == "slalom: path of the dipole"
    finally:
        fig.clear()


def test_paths_figure(paper_sims):
    from electroloc import plotting

    sims = [paper_sims[n] for n in PAPER_SCENARIOS]
    fig = plotting.paths_figure(sims)
    try:
        assert len(fig.axes) == 3
        for i, (ax, sim) in enumerate(zip(fig.axes, sims)):
            assert ax.get_title() == f"({'abc'[i]}) {sim.scenario.name}"
            line = path_line(ax, sim.trajectory)
            np.testing.assert_array_equal(line.get_xdata(), sim.trajectory.x)
            np.testing.assert_array_equal(line.get_ydata(), sim.trajectory.y)
            assert line.get_color() == f"C{i}"
    finally:
        fig.clear()


def test_save_writes_png(tmp_path, paper_sims):
    from electroloc import plotting

    path = plotting.save(plotting.path_figure(paper_sims["diagonal"]), tmp_path / "sub" / "p.png")
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 5_000


# ------------------------------------------------------------------ goldens
TRAJECTORY_TOL = {
    "t": (0.0, 1e-12),
    "x": (1e-9, 1e-12), "y": (1e-9, 1e-12), "psi": (1e-9, 1e-12),
    "d": (1e-9, 1e-12), "alpha": (1e-9, 1e-12),
    "V": (0.0, 1e-12), "psi_dot": (1e-9, 1e-12),
}
# Currents: the clean ones to 1e-9 relative; the noisy ones also to 1e-13 A
# absolute (1e-5 of the 1e-8 A noise), so a changed noise stream is caught.
CURRENT_TOL = (1e-9, 1e-13)


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_golden_trajectory(golden, paper_sims, name):
    frame = trajectory_table(paper_sims[name].trajectory).iloc[::10].reset_index(drop=True)
    golden.check(frame, f"simulate/{name}-trajectory", TRAJECTORY_TOL)


@pytest.mark.parametrize("sensor", ["two-spheres", "four-hemispheres"])
@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_golden_measurements(golden, paper_sims, name, sensor):
    sim = paper_sims[name]
    frame = measurements_table(sim.trajectory.t, sim.measurements[sensor]).iloc[::10].reset_index(drop=True)
    tolerances = {c: CURRENT_TOL for c in frame.columns if c != "t"}
    tolerances["t"] = (0.0, 1e-12)
    golden.check(frame, f"simulate/{name}-measurements-{sensor}", tolerances)
