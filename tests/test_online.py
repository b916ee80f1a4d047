"""The online estimator and ``electroloc track``: the batch path's numbers, one sample at a time.

The reference everywhere is :func:`electroloc.estimate.estimate` on the
same log: the online estimator must give its detection sample and, at every
sample, its estimates, covariances, NIS and flags bit for bit.
"""

from __future__ import annotations

import math
import pickle
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import electroloc
from conftest import SCENARIOS
from electroloc import OnlineEstimator, SampleError, ScenarioError
from electroloc.cli import main
from electroloc.estimate import build_filter, estimate, log_steps
from electroloc.logs import Log, write_log
from electroloc.metrics import DetectionLatch, detection_index
from electroloc.motion import StepInputs
from electroloc.observers.base import BatchFilter, FilterProblem, FilterState, StepTables
from electroloc.scenario import load_config, override

#: The slalom test's observers as an observer configuration (free values from the model).
CONFIG = """
name: cfg
noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}
detection: {mode: relative, threshold: 8.0e-4}
observers:
  - name: Ofk1
    sensor: two-spheres
    filter: FILTER
    initial_estimates: [[2.5, 0.1], [3.0, -0.5]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
  - name: Ofk2
    sensor: four-hemispheres
    filter: FILTER
    initial_estimates: [[2.5, 0.1]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
"""


@pytest.fixture(scope="module")
def slalom():
    """The slalom test's first 6 s (detection at 3.9 s), simulated once."""
    scenario = override(electroloc.load_scenario(SCENARIOS / "slalom.yaml"), {"duration": 6.0})
    return electroloc.simulate(scenario)


def gappy(log: Log) -> Log:
    """The log with a 0.3 s gap after detection, a sample with every channel missing and one with one missing,
    and times that are not exact multiples of the step (as a recorded clock's)."""
    keep = np.r_[0:450, 480:log.n_samples]
    y = log.y[keep].copy()
    y[470] = np.nan
    y[500, -1] = np.nan
    t = log.t[keep] + 1e-7 * np.sin(np.arange(len(keep)))
    return Log(log.sensor, log.channels, t, log.V[keep], log.psi_dot[keep], y, log.d[keep], log.alpha[keep],
               log.free_values)


def config(tmp_path: Path, filter_name: str = "ekf", text: str = CONFIG):
    path = tmp_path / f"cfg-{filter_name}.yaml"
    path.write_text(text.replace("FILTER", filter_name))
    return load_config(path)


def run_online(est: OnlineEstimator, log: Log) -> dict:
    results = [est.step(log.t[k], log.V[k], log.psi_dot[k], log.y[k]) for k in range(log.n_samples)]
    return {"x": np.stack([r.x for r in results]), "P": np.stack([r.P for r in results]),
            "nis": np.stack([r.nis for r in results]), "diverged": np.stack([r.diverged for r in results]),
            "active": np.array([r.active for r in results]), "warnings": [w for r in results for w in r.warnings]}


def assert_same_as_estimate(online: dict, run, start: int) -> None:
    res = run.result
    for name in ("x", "P", "nis", "diverged"):
        np.testing.assert_array_equal(online[name], getattr(res, name), err_msg=name)  # bit for bit
    np.testing.assert_array_equal(np.broadcast_to(online["active"][:, None], res.active.shape), res.active)
    assert int(run.start[0]) == start


# --------------------------------------------------------- equal to estimate
@pytest.mark.parametrize("filter_name", ["ekf", "ukf"])
def test_the_online_estimator_is_estimate_bit_for_bit_with_gaps_and_missing_samples(slalom, tmp_path, filter_name):
    cfg = config(tmp_path, filter_name)
    for name, sensor in (("Ofk1", "two-spheres"), ("Ofk2", "four-hemispheres")):
        log = gappy(slalom.log(sensor))
        assert np.ptp(np.diff(log.t)) > 0.29  # irregular, with its gap
        run = estimate(log, cfg, [name]).runs[name]
        est = OnlineEstimator(cfg, name)
        online = run_online(est, log)
        assert 300 < run.start[0] < 450  # detected before the gap, so the filter predicts through it
        assert est.detection_sample == int(run.start[0])
        assert_same_as_estimate(online, run, est.detection_sample)
        assert online["active"][-1] and np.isfinite(online["nis"][-1]).all()
        assert any("a gap of 0.3" in w for w in online["warnings"]), online["warnings"]


def test_the_paper_scenario_as_simulated_with_its_own_observers(slalom):
    # A scenario's observers with free_value: model, on the simulated log as it is.
    for spec in slalom.scenario.observers:
        log = slalom.log(spec.sensor)
        run = estimate(log, slalom.scenario, [spec.name]).runs[spec.name]
        est = OnlineEstimator(slalom.scenario, spec.name, free_values=log.free_values)
        assert_same_as_estimate(run_online(est, log), run, est.detection_sample)


def test_one_initial_estimate_of_a_batch(slalom, tmp_path):
    cfg = config(tmp_path)
    log = gappy(slalom.log("two-spheres"))
    batch = estimate(log, cfg, ["Ofk1"]).runs["Ofk1"].result
    # The array path for one run: run 1 of the batch, bit for bit.
    alone = run_online(OnlineEstimator(cfg, "Ofk1", initial=1, batch=True), log)
    np.testing.assert_array_equal(alone["x"][:, 0], batch.x[:, 1])
    np.testing.assert_array_equal(alone["P"][:, 0], batch.P[:, 1])
    # The single-run path (floats): estimate with that one initial estimate.
    single_cfg = override(cfg, {"observers[Ofk1].initial_estimates": [[3.0, -0.5]]})
    single = estimate(log, single_cfg, ["Ofk1"]).runs["Ofk1"]
    fast = run_online(OnlineEstimator(cfg, "Ofk1", initial=1), log)
    assert_same_as_estimate(fast, single, int(single.start[0]))
    # and it agrees with the batch path to rounding.
    np.testing.assert_allclose(fast["x"][:, 0], batch.x[:, 1], rtol=1e-9, atol=1e-12)


def test_detection_follows_detection_index_sample_by_sample():
    rng = np.random.default_rng(3)
    for trial in range(300):
        persistence = int(rng.integers(1, 5))
        mode = ("relative", "sigma")[trial % 2]
        values = 1.0 + rng.normal(0.0, 1.0, int(rng.integers(1, 40))) * 0.01
        values[rng.random(values.size) < 0.15] = np.nan
        args = (1.0, 0.01 if mode == "relative" else 1.0, mode, 0.01, persistence)
        expected = int(detection_index(values, *args))
        latch = DetectionLatch(*args)
        flags = [latch.push(float(v)) for v in values]
        first = flags.index(True) if any(flags) else values.size
        assert first == expected and (latch.index if latch.latched else values.size) == expected
        assert all(flags[first:])  # it latches


def test_one_step_tables_are_the_vectorised_ones_bit_for_bit():
    rng = np.random.default_rng(7)
    n = 500
    t = np.cumsum(rng.uniform(1e-3, 0.5, n))
    V, w = rng.uniform(-3, 3, n), rng.uniform(-2, 2, n)
    steps = log_steps(t, V, w)
    Q = np.array([[2e-4, 3e-6], [1e-6, 5e-4]])
    sensor = electroloc.load_sensor("two-spheres").bind({"conductivity": 0.01, "tension": 1.0, "radius": 0.05,
                                                         "spacing": 1.0})
    whole = StepTables.of(FilterProblem(sensor, np.diff(t), steps, Q, np.eye(1)))
    intensity = StepTables.intensity(Q)
    for k in range(n - 1):
        u = StepInputs(float(V[k]), 0.5 * (float(V[k]) + float(V[k + 1])), float(V[k + 1]), float(w[k]),
                       0.5 * (float(w[k]) + float(w[k + 1])), float(w[k + 1]))
        one = StepTables.one(float(t[k + 1] - t[k]), u, intensity)
        for field in ("dd0", "f0", "dalpha", "q", "Vh", "wh", "dt"):
            assert getattr(one, field)[0] == getattr(whole, field)[k], (field, k)


def test_the_default_retargeting_rebuilds_the_filter_and_gives_the_same_prediction(slalom, tmp_path):
    cfg = override(config(tmp_path), {"observers[Ofk1].input_noise": {"V": 0.02, "psi_dot": 0.01}})
    log = gappy(slalom.log("two-spheres"))
    filt = build_filter(cfg, cfg.observers[0], log)
    steps = log_steps(log.t, log.V, log.psi_dot)
    for state in (FilterState(2.0, 0.4, 0.3, 0.01, 0.2), FilterState.from_arrays(
            np.array([[2.0, 0.4], [1.5, -2.0]]), np.array([np.eye(2), 2 * np.eye(2)]), batch=True)):
        for k in (0, 200, 449, 560):
            u = StepInputs(*(float(getattr(steps, f)[k]) for f in ("V0", "Vh", "V1", "w0", "wh", "w1")))
            dt = float(filt.problem.dts[k])
            expected = filt.predict(state, k).components()
            fast = filt.for_step(dt, u).predict(state, 0).components()
            rebuilt = BatchFilter.for_step(filt, dt, u)
            assert type(rebuilt) is type(filt) and rebuilt.problem.n_steps == 1
            for a, b, c in zip(expected, fast, rebuilt.predict(state, 0).components()):
                np.testing.assert_array_equal(a, b)
                np.testing.assert_array_equal(a, c)


# ------------------------------------------------------------- bad samples
def test_a_time_that_does_not_increase_is_refused_and_changes_nothing(slalom, tmp_path):
    cfg = config(tmp_path)
    log = slalom.log("two-spheres")
    est, reference = OnlineEstimator(cfg, "Ofk1"), OnlineEstimator(cfg, "Ofk1")
    for k in range(420):
        a = est.step(log.t[k], log.V[k], log.psi_dot[k], log.y[k])
        reference.step(log.t[k], log.V[k], log.psi_dot[k], log.y[k])
        if k == 410:
            for t in (log.t[k], log.t[k] - 0.5):
                with pytest.raises(SampleError, match=r"t = .* s (repeats the time|goes back in time)") as info:
                    est.step(t, log.V[k], log.psi_dot[k], log.y[k])
                assert info.value.field == "t" and info.value.value == t
                again = pickle.loads(pickle.dumps(info.value))  # errors cross process boundaries
                assert (again.field, again.value, str(again)) == ("t", t, str(info.value))
            with pytest.raises(SampleError, match="has 2 value.*1 channel") as info:
                est.step(log.t[k] + 1e-3, 1.0, 0.0, [1.0, 2.0])
            with pytest.raises(SampleError, match="V must be finite"):
                est.step(log.t[k] + 1e-3, math.nan, 0.0, [1.0])
            with pytest.raises(SampleError, match="channel I must be finite"):
                est.step(log.t[k] + 1e-3, 1.0, 0.0, [math.inf])
            with pytest.raises(SampleError, match="t must be a number, got 'soon'"):
                est.step("soon", 1.0, 0.0, [1.0])
    b = reference.step(log.t[420], log.V[420], log.psi_dot[420], log.y[420])
    a = est.step(log.t[420], log.V[420], log.psi_dot[420], log.y[420])
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    assert a.sample == b.sample == 420 and a.active


def test_observer_choice_and_results_are_checked(slalom, tmp_path):
    cfg = config(tmp_path)
    with pytest.raises(ScenarioError, match=r"has 2 observers \(Ofk1, Ofk2\); name the one"):
        OnlineEstimator(cfg)
    with pytest.raises(ScenarioError, match="has no observer 'Ofk3'; it has Ofk1, Ofk2"):
        OnlineEstimator(cfg, "Ofk3")
    with pytest.raises(ScenarioError, match="initial=2 is not an index from 0 to 1"):
        OnlineEstimator(cfg, "Ofk1", initial=2)
    with pytest.raises(TypeError, match="got dict"):
        OnlineEstimator({"observers": []})
    truth = override(slalom.scenario, {"observers[Ofk1].free_value": "truth"})
    with pytest.raises(ScenarioError, match="pass free_values"):
        OnlineEstimator(truth, "Ofk1")
    est = OnlineEstimator(tmp_path / "cfg-ekf.yaml", "Ofk1")  # a path, read with load_config
    result = est.step(0.0, 1.0, 0.0, [3.3e-3])
    assert result.x.shape == (2, 2) and result.P.shape == (2, 2, 2) and not result.active
    np.testing.assert_array_equal(result.x, [[2.5, 0.1], [3.0, -0.5]])
    np.testing.assert_array_equal(result.d_hat, [2.5, 3.0])
    with pytest.raises(ValueError, match="read-only"):
        result.x[0, 0] = 1.0
    with pytest.raises(AttributeError):
        result.t = 1.0  # type: ignore[misc]


# ----------------------------------------------------------------- track
def track_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "electroloc.cli", "track", *args]


@pytest.fixture(scope="module")
def logged(slalom, tmp_path_factory):
    """The gappy two-spheres log as a CSV file, its configuration, and estimate's estimates.csv of it."""
    folder = tmp_path_factory.mktemp("track")
    one = CONFIG.replace("FILTER", "ekf").split("  - name: Ofk2")[0].replace(", dI_front: 1.0e-8, dI_rear: 1.0e-8", "")
    (folder / "cfg.yaml").write_text(one)
    log_path = write_log(gappy(slalom.log("two-spheres")), folder / "log")
    result = CliRunner().invoke(main, ["estimate", str(log_path), "--config", str(folder / "cfg.yaml"),
                                       "--out", str(folder / "est")])
    assert result.exit_code == 0, result.output
    return folder, log_path, (folder / "est" / "estimates.csv").read_text().splitlines()


def by_init_then_time(lines: list[str]) -> list[str]:
    return sorted(lines, key=lambda line: (int(line.split(",")[2]), float(line.split(",")[0])))


@pytest.mark.slow
def test_track_in_a_pipe_reproduces_estimate_row_for_row(logged):
    folder, log_path, expected = logged
    proc = subprocess.run(track_command("--config", str(folder / "cfg.yaml")), input=log_path.read_bytes(),
                          capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr.decode()
    lines = proc.stdout.decode().splitlines()
    assert lines[0] == expected[0] == "t,observer,init,d,alpha,d_hat,alpha_hat,P_dd,P_da,P_aa,active,diverged"
    # estimates.csv is by initial estimate, then time; track writes each sample's rows as it comes.
    assert [line.split(",")[2] for line in lines[1:5]] == ["0", "1", "0", "1"]
    assert by_init_then_time(lines[1:]) == expected[1:]
    err = proc.stderr.decode()
    assert "track: detection at t = " in err and "warning: observer Ofk1: a gap of 0.3" in err
    assert f"{len(expected[1:]) // 2} sample(s), 0 bad row(s) skipped" in err


BAD = [
    ("0.05,1,0.1,abc,2.5,0.3", "line {n}, column I: is not a number"),
    ("0.051,1,0.1", "line {n}: has 3 fields; the header has 6"),
    ("0.02,1,0.1,0.0033,2.5,0.3", "line {n}, column t: goes back in time (t = 0.02 s after 0.03 s at line 6)"),
    ("0.052,1,inf,0.0033,2.5,0.3", "line {n}, column psi_dot: must be finite"),
    ("0.053,,0.1,0.0033,2.5,0.3", "line {n}, column V: is empty or NaN"),
    ("9" * 70_000, "line {n}: is longer than 65536 bytes"),
]


def test_bad_rows_are_reported_with_their_line_and_skipped_or_stop_the_stream(logged):
    folder, log_path, expected = logged
    lines = log_path.read_text().splitlines()  # line 1 the header comment, 2 the column names
    good = lines[:6]  # samples at lines 3 to 6 (t = 0 to 0.03)
    text = "\n".join(good + ["# a comment", ""] + [row for row, _ in BAD] + lines[6:8]) + "\n"
    runner = CliRunner()
    result = runner.invoke(main, ["track", "--config", str(folder / "cfg.yaml")], input=text.encode())
    assert result.exit_code == 0, result.output
    out = result.stdout.splitlines()
    assert len(out) == 1 + 2 * 6 and out[0] == expected[0]  # 4 + 2 good samples, 2 rows each
    assert by_init_then_time(out[1:]) == by_init_then_time([r for r in expected[1:] if float(r.split(",")[0]) < 0.055])
    for i, (_, message) in enumerate(BAD):
        assert f"warning: <stdin>: {message.format(n=9 + i)}" in result.stderr, (message, result.stderr)
    assert f"{len(BAD)} bad row(s) skipped" in result.stderr
    stop = runner.invoke(main, ["track", "--config", str(folder / "cfg.yaml"), "--on-bad-row", "stop"],
                         input=text.encode())
    assert stop.exit_code == 2 and "Traceback" not in stop.output
    assert stop.stderr.strip().endswith("electroloc: error: <stdin>: line 9, column I: is not a number")
    assert len(stop.stdout.splitlines()) == 1 + 2 * 4


def test_track_refuses_a_bad_header_a_wrong_unit_and_bad_options(logged, tmp_path):
    folder, log_path, _ = logged
    runner = CliRunner()
    cfg = ["track", "--config", str(folder / "cfg.yaml")]
    cases = [
        (cfg, "t,V,psi_dot,I,d\n0,1,0,0.0033,2\n", "<stdin>: line 1, column alpha: missing: the truth columns"),
        (cfg, "t,V,psi_dot,J\n", "line 1, column J: is not a column of a 'two-spheres' log"),
        (cfg, "t,V,psi_dot,I\n0,1,0,3.3\n", "line 2, column I: its typical value (3.3) is 1e+03 times the model's "
                                             "free value (0.0033 A): is the column in mA instead of A?"),
        # A sample no robot has (PLAUSIBILITY, as estimate checks a log): a unit read wrong, so it stops the stream.
        (cfg, "t,V,psi_dot,I\n0,1,200,0.0033\n0.02,1,0.1,0.0033\n",
         "<stdin>: line 2, column psi_dot: 200 rad/s is implausible (a log's |psi_dot| is at most 2 pi rad/s (one turn "
         "a second)): is it in deg/s? add \"units: {psi_dot: deg/s}\" to the log: block of "),
        (cfg + ["--idle-timeout", "1"], "", "--idle-timeout: needs --follow"),
        (cfg + ["--follow", str(tmp_path / "none.csv")], "", "--follow: " + str(tmp_path / "none.csv") + ": not found"),
        (["track", "--config", str(tmp_path / "cfg-ekf.yaml")], "",
         "has 2 observers (Ofk1, Ofk2); name the one to run; use --observer NAME"),
    ]
    config(tmp_path)
    for args, text, message in cases:
        result = runner.invoke(main, args, input=text.encode())
        assert result.exit_code == 2, (args, result.output)
        assert message in result.stderr and "Traceback" not in result.output, (message, result.stderr)
        assert "d_hat" not in result.stdout


class Lines:
    """A process's output lines, read by a thread (so a test can wait for one with a time-out)."""

    def __init__(self, stream):
        self.queue: queue.Queue = queue.Queue()
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream):
        for line in iter(stream.readline, b""):
            self.queue.put(line.decode())
        self.queue.put(None)

    def get(self, timeout: float = 30.0) -> str | None:
        return self.queue.get(timeout=timeout)

    def rest(self) -> list[str]:
        self.thread.join(timeout=30)
        out = []
        while not self.queue.empty():
            line = self.queue.get()
            if line is not None:
                out.append(line)
        return out


def start(args: list[str], **kwargs) -> tuple[subprocess.Popen, Lines]:
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)
    return proc, Lines(proc.stdout)


@pytest.mark.slow
def test_follow_reads_a_growing_file_until_it_is_idle_or_terminated(logged, tmp_path):
    folder, log_path, expected = logged
    n = len(expected[1:]) // 2
    lines = log_path.read_text().splitlines(keepends=True)
    for ending in ("idle", "SIGTERM"):
        grow = tmp_path / f"grow-{ending}.csv"
        grow.write_text("".join(lines[:2]))
        extra = ["--idle-timeout", "2"] if ending == "idle" else []
        began = time.monotonic()
        proc, out = start(track_command("--config", str(folder / "cfg.yaml"), "--follow", str(grow), *extra))
        time.sleep(0.5)
        for k in range(2, 6):  # line k + 1 of the file, sample k - 2
            with grow.open("a") as fh:
                fh.write(lines[k])
            if k == 2:
                assert out.get() == expected[0] + "\n"  # the header, with the first row
            rows = [out.get().strip(), out.get().strip()]  # one per initial estimate, as soon as the row is written
            assert by_init_then_time(rows) == [expected[k - 1], expected[k - 1 + n]]
        with grow.open("a") as fh:
            fh.write(lines[6][:6])  # part of a row (of its time): not a row until its newline
        if ending == "SIGTERM":
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
        err = proc.stderr.read().decode()
        assert code == 0 and "Traceback" not in err, err
        assert out.rest() == []
        assert time.monotonic() - began < 30
        if ending == "SIGTERM":
            assert "track: ended by SIGTERM: 4 sample(s), 0 bad row(s) skipped" in err, err
        else:  # the file ended, idle, on half a row: a bad row
            assert "line 7: has 1 fields; the header has 6; row skipped" in err, err
            assert "track: 4 sample(s), 1 bad row(s) skipped" in err, err


@pytest.mark.slow
def test_sigint_ends_a_piped_track_cleanly_and_a_broken_pipe_quietly(logged):
    folder, log_path, expected = logged
    lines = log_path.read_text().splitlines(keepends=True)
    proc, out = start(track_command("--config", str(folder / "cfg.yaml")), stdin=subprocess.PIPE)
    proc.stdin.write("".join(lines[:4]).encode())
    proc.stdin.flush()
    assert out.get() == expected[0] + "\n"
    assert [out.get() for _ in range(4)]  # two samples, two rows each
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=30)
    err = proc.stderr.read().decode()
    assert code == 130 and "Traceback" not in err and "track: ended by SIGINT: 2 sample(s)" in err, err
    assert out.rest() == []
    proc.stdin.close()
    # A reader that goes away: track ends quietly.
    proc = subprocess.Popen(track_command("--config", str(folder / "cfg.yaml")), stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdin.write("".join(lines[:3]).encode())
    proc.stdin.flush()
    assert proc.stdout.readline().decode() == expected[0] + "\n"
    proc.stdout.close()
    try:
        for line in lines[3:40]:
            proc.stdin.write(line.encode())
            proc.stdin.flush()
            time.sleep(0.01)
        proc.stdin.close()
    except BrokenPipeError:
        pass  # it ended before reading all of them
    code = proc.wait(timeout=30)
    err = proc.stderr.read().decode()
    assert code == 0 and "Traceback" not in err and "Broken pipe" not in err, err
    assert "sample(s)" not in err  # it ended on the broken pipe, not at the end of its input


def test_a_line_of_megabytes_is_one_bad_row(logged):
    folder, _, _ = logged
    endless = b"t,V,psi_dot,I\n" + b"1" * 5_000_000 + b"\n0,1,0,0.0033\n"
    result = CliRunner().invoke(main, ["track", "--config", str(folder / "cfg.yaml")], input=endless)
    assert result.exit_code == 0, result.output
    assert "line 2: is longer than 65536 bytes" in result.stderr
    assert len(result.stdout.splitlines()) == 3


def test_a_row_is_written_as_write_csv_writes_it(tmp_path):
    import pandas as pd

    from electroloc.outputs import csv_row, write_csv

    frame = pd.DataFrame({"t": [0.1, -0.0, 1e-300, 2.0 / 3.0], "observer": ["O", "a,b", 'say "x"', "O"],
                          "init": [0, 1, 2, 3], "d": [math.nan, math.inf, -1.5, 123456789012345.0]})
    written = write_csv(frame, tmp_path / "t.csv").read_text().splitlines(keepends=True)
    assert written[1:] == [csv_row(row) for row in frame.itertuples(index=False)]
    assert written[2] == '0,"a,b",1,inf\n'
