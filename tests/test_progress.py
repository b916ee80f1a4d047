"""Progress on stderr (electroloc.progress): ETA, periodic lines off a terminal, a bar on one."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc import cli
from electroloc import montecarlo as mc
from electroloc.progress import ProgressBar, format_duration
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate

EKF_VS_UKF = SCENARIOS / "extra" / "ekf-vs-ukf.yaml"


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class _Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("seconds, text", [
    (0.04, "0.0 s"), (0.44, "0.4 s"), (9.94, "9.9 s"), (12.4, "12 s"), (59.4, "59 s"),
    (106, "1 min 46 s"), (3599, "59 min 59 s"), (7500, "2 h 05 min"),
])
def test_format_duration(seconds, text):
    assert format_duration(seconds) == text


def test_log_lines_announce_an_estimate_then_come_every_interval():
    clock, log = _Clock(), io.StringIO()
    # Half the units are cheap (0.01 s), half dear (0.1 s): 5.5 s in all.
    bar = ProgressBar(100, "slalom: 20000 runs", stream=log, costs=[(50, 0.01), (50, 0.1)], unit="samples",
                      interval=5.0, clock=clock)
    assert bar.estimate == pytest.approx(5.5)
    bar.begin()
    assert log.getvalue() == "slalom: 20000 runs: 100 samples, estimated 5.5 s\n"  # before any work
    clock.now += 4.0
    bar.update(10)
    assert log.getvalue().count("\n") == 1  # not yet 5 s
    clock.now += 1.0  # 5 s elapsed, the 50 cheap units done: 0.5 s of model in 5 s, 10x slower than modelled
    bar.update(40)
    lines = log.getvalue().splitlines()
    # left: (5.5 - 0.5) modelled s at 10 real s per modelled s = 50 s
    assert lines[-1] == "slalom: 20000 runs:  50% (50/100 samples), 5.0 s elapsed, about 50 s left"
    clock.now += 2.0
    bar.update(10)
    assert len(log.getvalue().splitlines()) == 2  # the next line is due at 10 s
    clock.now += 3.0
    bar.update(10)  # 70 done at 10 s: modelled 0.5 + 2.0 = 2.5 s, left 3.0 modelled -> 12 s
    assert log.getvalue().splitlines()[-1] == "slalom: 20000 runs:  70% (70/100 samples), 10 s elapsed, about 12 s left"
    clock.now += 30.0
    bar.update(30)
    bar.close()
    assert log.getvalue().splitlines()[-1] == "slalom: 20000 runs: done in 40 s"


def test_without_a_cost_model_the_eta_is_linear():
    clock, log = _Clock(), io.StringIO()
    bar = ProgressBar(400, "x", stream=log, interval=1.0, clock=clock)
    bar.begin()
    assert log.getvalue() == "x: 400 steps\n" and bar.estimate is None and bar.eta() is None
    clock.now += 2.0
    bar.update(100)
    assert bar.eta() == pytest.approx(6.0)
    assert log.getvalue().splitlines()[-1] == "x:  25% (100/400 steps), 2.0 s elapsed, about 6.0 s left"


def test_short_work_in_a_log_is_one_line():
    clock, log = _Clock(), io.StringIO()
    bar = ProgressBar(10, "quick", stream=log, costs=[(10, 0.01)], clock=clock)
    bar.begin()
    clock.now += 0.3
    bar.update(10)
    bar.close()
    assert log.getvalue() == "quick: 10 steps, estimated 0.1 s\n"


def test_terminal_bar_only_after_the_delay_with_eta():
    clock, tty = _Clock(), _Tty()
    bar = ProgressBar(100, "run", stream=tty, clock=clock, delay=2.0)
    bar.begin()
    start = tty.getvalue()
    assert start == "run: 100 steps\n"
    clock.now += 1.0
    bar.update(10)
    assert tty.getvalue() == start  # under 2 s so far
    clock.now += 1.5
    bar.update(40)
    drawn = tty.getvalue()[len(start):]
    assert drawn.startswith("\rrun [###############               ]  50%  2.5 s, ETA 2.5 s")
    clock.now += 0.0625
    bar.update(1)
    assert tty.getvalue()[len(start):] == drawn  # at most 10 redraws a second
    clock.now += 1.9375
    bar.update(49)
    assert tty.getvalue().endswith(f"\rrun [{'#' * 30}] 100%  4.5 s, ETA 0.0 s")
    bar.close()
    # The last line drops the ETA and blanks what is left of the longer line before it.
    assert tty.getvalue().endswith(f"\rrun [{'#' * 30}] 100%  4.5 s" + " " * len(", ETA 0.0 s") + "\n")


def test_step_costs_cover_every_step_split_at_detection():
    """The cost model has one segment per (batch, idle/active) in on_step order, summing to total_steps."""
    sc = load_scenario(EKF_VS_UKF)
    sim = simulate(sc)

    class Tick:  # every reading 1 s after the last: each timed call lasts exactly 1 s
        t = 0.0

        def __call__(self):
            self.t += 1.0
            return self.t

    assert mc.step_costs(sim, 4, clock=Tick(), samples=10) == []  # too small to be worth an estimate
    segments = mc.step_costs(sim, 4, clock=Tick(), samples=10, minimum=0)
    assert sum(n for n, _ in segments) == mc.total_steps(sc)
    T = sc.n_steps + 1
    observers = [s for s in sc.observers]
    from electroloc.observe import detection_start

    expected = []
    sensors_seen = set()
    for sensor in dict.fromkeys(s.sensor for s in observers):
        for spec in (s for s in observers if s.sensor == sensor):
            nominal = int(detection_start(sc, spec, sim.measurements[spec.sensor].clean)[0])
            for _ in spec.initial_estimates:
                parts = [(nominal, 0.1), (T - nominal, 0.1)]  # 1 s per 10-sample pilot, idle and active alike
                if sensor not in sensors_seen:  # the noise draw, 1 s for min(4, 32) = 4 runs, on the first sample
                    sensors_seen.add(sensor)
                    parts = [(1, 0.1 + 1.0 * 4 / 4), (nominal - 1, 0.1), (T - nominal, 0.1)]
                expected += [p for p in parts if p[0] > 0]
    assert [n for n, _ in segments] == [n for n, _ in expected]
    np.testing.assert_allclose([c for _, c in segments], [c for _, c in expected])


@pytest.mark.slow
def test_observe_runs_logs_progress_while_it_works(monkeypatch, tmp_path):
    """Piped to a log, the estimate comes first and progress lines come during the work, not after it."""
    monkeypatch.setattr(cli, "ProgressBar", lambda *a, **k: ProgressBar(*a, **{**k, "interval": 0.0}))
    total = mc.total_steps(load_scenario(EKF_VS_UKF))
    for runs in (3, 200):  # 3 runs are too few to be worth a pilot; 200 are 10^6 run-samples
        out = tmp_path / f"out{runs}"
        res = CliRunner().invoke(cli.main, ["observe", str(EKF_VS_UKF), "--runs", str(runs), "--out", str(out)])
        assert res.exit_code == 0, res.output
        lines = res.stderr.splitlines()
        label = f"ekf-vs-ukf: {runs} runs: "
        first = next(i for i, l in enumerate(lines) if l.startswith(label))
        if runs == 3:
            assert lines[first] == f"{label}{total:,} filter samples"
        else:
            assert re.fullmatch(rf"{label}{total:,} filter samples, estimated [0-9.]+ s", lines[first]), lines[first]
        done = next(i for i, l in enumerate(lines) if l.startswith("Monte Carlo ekf-vs-ukf"))
        ticks = [l for l in lines[first + 1:done] if "% (" in l and "filter samples), " in l and " left" in l]
        assert len(ticks) == total  # one per sample here, with interval 0
        assert lines[done - 1].startswith(f"ekf-vs-ukf: {runs} runs: done in ")
