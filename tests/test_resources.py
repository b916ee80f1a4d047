"""Sizing work before it starts (electroloc.resources): memory available, estimates, refusals.

The memory available is read from fake ``/proc`` and cgroup trees under
``tmp_path`` (v1 and v2 layouts, limits and usage written by hand, so the
expected figure is known), and from real resource limits. The estimates are
checked against the peak memory of a real command in a fresh process, and
the refusal through the command line. The blocked pair search is checked
against the whole-grid evaluation it replaces.
"""

from __future__ import annotations

import os
import re
import resource
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from conftest import ROOT, SCENARIOS
from electroloc import resources
from electroloc.cli import main
from electroloc.errors import ResourceError
from electroloc.resources import Memory, Need, Plan, available_memory, check

GiB = 2**30


def fake_tree(root: Path, meminfo_kb: int | None = None, cgroup: str = "", mountinfo: str = "",
              files: dict[str, str] | None = None) -> Path:
    (root / "proc/self").mkdir(parents=True)
    if meminfo_kb is not None:
        (root / "proc/meminfo").write_text(f"MemTotal:       99999999 kB\nMemAvailable:   {meminfo_kb} kB\n")
    (root / "proc/self/cgroup").write_text(cgroup)
    (root / "proc/self/mountinfo").write_text(mountinfo)
    (root / "proc/self/status").write_text("VmSize:\t  100000 kB\nVmData:\t   50000 kB\n")
    for name, text in (files or {}).items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


#: This process's own resource limits (the fake trees below replace /proc and the cgroups, not these).
REAL_RLIMITS = resources._rlimit_headroom


@pytest.fixture(autouse=True)
def no_cap(monkeypatch):
    """No user cap, and no address-space or data limit of the process running the tests (under
    ``prlimit --as=...`` they would win over the fake trees' figures)."""
    monkeypatch.delenv("ELECTROLOC_MEMORY", raising=False)
    monkeypatch.setattr(resources, "_rlimit_headroom", lambda root: [])


def test_meminfo_alone(tmp_path):
    root = fake_tree(tmp_path, meminfo_kb=8 * 1024 * 1024)
    assert available_memory(root) == Memory(8 * GiB, "MemAvailable")


def test_cgroup_v2_limit_minus_usage_with_reclaimable_cache(tmp_path):
    root = fake_tree(
        tmp_path, meminfo_kb=16 * 1024 * 1024, cgroup="0::/jobs/me\n",
        mountinfo="30 25 0:26 / /sys/fs/cgroup rw,nosuid - cgroup2 cgroup2 rw\n",
        files={"sys/fs/cgroup/jobs/me/memory.max": f"{4 * GiB}\n",
               "sys/fs/cgroup/jobs/me/memory.current": f"{3 * GiB}\n",
               "sys/fs/cgroup/jobs/me/memory.stat": f"anon 1\ninactive_file {GiB}\n",
               "sys/fs/cgroup/jobs/memory.max": "max\n"})
    # 4 GiB limit, 3 GiB used of which 1 GiB is reclaimable page cache: 2 GiB left.
    assert available_memory(root) == Memory(2 * GiB, "cgroup memory.max")


def test_cgroup_v2_an_ancestor_can_be_the_tighter_limit(tmp_path):
    root = fake_tree(
        tmp_path, meminfo_kb=16 * 1024 * 1024, cgroup="0::/jobs/me\n",
        mountinfo="30 25 0:26 / /sys/fs/cgroup rw - cgroup2 cgroup2 rw\n",
        files={"sys/fs/cgroup/jobs/me/memory.max": "max\n", "sys/fs/cgroup/jobs/me/memory.current": "0\n",
               "sys/fs/cgroup/jobs/memory.max": f"{GiB}\n", "sys/fs/cgroup/jobs/memory.current": f"{GiB // 4}\n"})
    assert available_memory(root) == Memory(3 * GiB // 4, "cgroup memory.max")


def test_cgroup_v1_with_its_no_limit_value(tmp_path):
    mount = "36 32 0:33 / /sys/fs/cgroup/memory rw,relatime - cgroup cgroup rw,memory\n"
    files = {"sys/fs/cgroup/memory/box/memory.limit_in_bytes": f"{6 * GiB}\n",
             "sys/fs/cgroup/memory/box/memory.usage_in_bytes": f"{2 * GiB}\n",
             "sys/fs/cgroup/memory/box/memory.stat": "total_inactive_file 0\n",
             "sys/fs/cgroup/memory/memory.limit_in_bytes": "9223372036854771712\n"}
    root = fake_tree(tmp_path / "a", 16 * 1024 * 1024, "4:memory:/box\n0::/\n", mount, files)
    assert available_memory(root) == Memory(4 * GiB, "cgroup memory.limit_in_bytes")
    # The machine-wide "no limit" (2^63 rounded to a page) is no limit.
    files["sys/fs/cgroup/memory/box/memory.limit_in_bytes"] = "9223372036854771712\n"
    root = fake_tree(tmp_path / "b", 16 * 1024 * 1024, "4:memory:/box\n0::/\n", mount, files)
    assert available_memory(root) == Memory(16 * GiB, "MemAvailable")


def test_a_container_sees_its_own_cgroup_as_the_root(tmp_path):
    root = fake_tree(tmp_path, 16 * 1024 * 1024, "0::/\n", "30 25 0:26 / /sys/fs/cgroup rw - cgroup2 cgroup2 rw\n",
                     {"sys/fs/cgroup/memory.max": f"{GiB}\n", "sys/fs/cgroup/memory.current": "0\n"})
    assert available_memory(root) == Memory(GiB, "cgroup memory.max")


def test_the_data_limit_counts_and_the_user_can_cap(tmp_path, monkeypatch):
    monkeypatch.setattr(resources, "_rlimit_headroom", REAL_RLIMITS)
    if resource.getrlimit(resource.RLIMIT_AS)[0] != resource.RLIM_INFINITY:
        pytest.skip("an address-space limit is set on the test process (it would be the tighter limit)")
    root = fake_tree(tmp_path, meminfo_kb=64 * 1024 * 1024)
    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    used = int(open("/proc/self/status").read().split("VmData:")[1].split()[0]) * 1024
    limit = used + 3 * GiB  # room for this process; the fake status says 50,000 kB are in use
    if hard != resource.RLIM_INFINITY and hard < limit:
        pytest.skip("the hard data limit is lower than the test needs")
    resource.setrlimit(resource.RLIMIT_DATA, (limit, hard))
    try:
        assert available_memory(root) == Memory(limit - 50_000 * 1024, "RLIMIT_DATA")
    finally:
        resource.setrlimit(resource.RLIMIT_DATA, (soft, hard))
    monkeypatch.setenv("ELECTROLOC_MEMORY", "1.5e9")
    assert available_memory(root) == Memory(1_500_000_000, "ELECTROLOC_MEMORY")
    monkeypatch.setenv("ELECTROLOC_MEMORY", "2GiB")
    assert available_memory(root) == Memory(2 * GiB, "ELECTROLOC_MEMORY")
    for bad in ("lots", "-1", "0", "4X"):  # never silently ignored
        monkeypatch.setenv("ELECTROLOC_MEMORY", bad)
        with pytest.raises(ResourceError, match="^ELECTROLOC_MEMORY: must be"):
            available_memory(root)


def test_memory_caps_with_units():
    assert [resources.memory_cap(t) for t in ("4e9", "4G", "4 GB", "512M", "1.5k", "100")] == [
        4 * 10**9, 4 * 10**9, 4 * 10**9, 512 * 10**6, 1500, 100]
    assert resources.memory_cap("4GiB") == 4 * GiB and resources.memory_cap("512MiB") == 512 * 2**20


def test_a_bad_cap_is_one_line_through_the_command_line(tmp_path):
    res = CliRunner(env={"ELECTROLOC_MEMORY": "lots"}).invoke(
        main, ["simulate", str(SCENARIOS / "perpendicular.yaml"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and res.stderr.startswith("electroloc: error: ELECTROLOC_MEMORY: must be"), res.output
    assert not (tmp_path / "o").exists()


def test_nothing_known_refuses_nothing(tmp_path):
    assert available_memory(fake_tree(tmp_path)) is None  # no /proc/meminfo, no cgroup: as on macOS
    huge = Plan("simulate", (Need("x.yaml: everything", 10**15, 0, 0.0, "dt", "x.yaml"),))
    check(huge, None)


# --------------------------------------------------------------- the rule and its refusal
def test_peak_is_every_held_part_and_the_largest_transient():
    plan = Plan("observe", (Need("a", 100, 1000, 1.0, "dt", "a.yaml"), Need("b", 200, 50, 2.0, "dt", "b.yaml")))
    assert plan.peak == resources.BASE_BYTES + 300 + 1000
    assert plan.seconds == 3.0 and plan.largest().what == "a"


def test_the_message_names_the_file_and_key_of_the_largest_need():
    plan = Plan("simulate", (Need("small.yaml: 1e3 samples", 10**6, 10**6, 0.0, "dt", "small.yaml", "raise dt"),
                             Need("big.yaml: 1e8 samples", 40 * GiB, 5 * GiB, 0.0, "dt", "big.yaml", "raise dt")))
    with pytest.raises(ResourceError) as info:
        check(plan, Memory(8 * GiB, "cgroup memory.max"))
    err = info.value
    assert str(err).startswith("big.yaml: dt: simulate would need about 45.1 GiB of memory (big.yaml: 1e8 samples), "
                               "and 8.0 GiB is available (cgroup memory.max); raise dt")
    assert err.key == "dt" and err.needed == plan.peak and err.available == 8 * GiB


def test_the_suggested_runs_fit():
    from electroloc.scenario import load_scenario

    scs = [load_scenario(SCENARIOS / "diagonal.yaml")]
    memory = Memory(2 * GiB, "test")
    with pytest.raises(ResourceError) as info:
        check(resources.estimate_montecarlo(scs, 100_000), memory)
    most = int(re.search(r"use at most about (\d+) runs", str(info.value)).group(1))
    assert 1_000 < most < 100_000
    check(resources.estimate_montecarlo(scs, most), memory)  # fits
    with pytest.raises(ResourceError):
        check(resources.estimate_montecarlo(scs, int(most * 1.2)), memory)


def test_every_command_is_sized_before_any_work(tmp_path):
    """With 100 MiB allowed, each command refuses the large scenario before writing anything."""
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.update(dt=1e-5)
    path = tmp_path / "big.yaml"
    path.write_text(yaml.safe_dump(data))
    env = {"ELECTROLOC_MEMORY": str(100 * 2**20)}
    log = tmp_path / "log.csv"
    log.write_text("t,V,psi_dot,I\n" + "".join(f"{k * 0.01:.2f},1,0,0.0033\n" for k in range(400_000)))
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump({"name": "c", "observers": [data["observers"][0]]}))
    for args, key in ((["simulate", path], f"{path}: dt: "), (["observe", path], f"{path}: dt: "),
                      # even one run of big.yaml does not fit: its dt is named, not --runs
                      (["observe", path, "--runs", "50"], f"{path}: dt: "),
                      (["observability", path], f"{path}: dt: "),
                      (["validate", path], f"{path}: dt: "),
                      (["estimate", log, "--config", config], "LOG: "),
                      (["calibrate", log, "--config", config, "--sensor", "two-spheres"], "LOG: ")):
        out = tmp_path / "out"
        res = CliRunner(env=env).invoke(main, [*map(str, args), "--out", str(out)])
        assert res.exit_code == 2, (args, res.output[-2000:])
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith(f"electroloc: error: {key}") and "(ELECTROLOC_MEMORY)" in line, line
        assert not out.exists()


def test_estimate_sizes_the_filters_on_the_log_it_read(tmp_path):
    """A short log passes the reading check, and 1,000 initial estimates on it are refused naming the config."""
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    observer = dict(data["observers"][0], initial_estimates=[[2.0 + k * 1e-3, 0.1] for k in range(1000)])
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump({"name": "c", "observers": [observer]}))
    log = tmp_path / "log.csv"
    log.write_text("t,V,psi_dot,I\n" + "".join(f"{k * 0.01:.2f},0.1,0,0.0033\n" for k in range(20_000)))
    out = tmp_path / "out"
    res = CliRunner(env={"ELECTROLOC_MEMORY": str(100 * 2**20)}).invoke(
        main, ["estimate", str(log), "--config", str(config), "--out", str(out)])
    assert res.exit_code == 2, res.output[-2000:]
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith(f"electroloc: error: {config}: observers: estimate would need about "), line
    assert "20000 samples, 1000 observer run(s)" in line and "list fewer initial_estimates" in line
    assert not out.exists()


def test_out_of_memory_says_what_makes_this_command_smaller(tmp_path, monkeypatch):
    import electroloc.logs

    def exhausted(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(electroloc.logs, "read_log", exhausted)
    config = ROOT / "examples" / "aquarium" / "config.yaml"
    res = CliRunner().invoke(main, ["estimate", str(ROOT / "examples" / "aquarium" / "bench-log.csv"), "--config",
                                    str(config), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("electroloc: error: out of memory") and "a shorter log or fewer initial_estimates" in line
    assert "--runs" not in line and not (tmp_path / "o").exists()


def test_a_long_job_says_how_long(tmp_path):
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.update(dt=1e-4, observability={"window": 1.0})
    from electroloc.scenario import from_mapping, load_scenario

    sc = from_mapping(data, "x.yaml", tmp_path)
    plan = resources.estimate_observability([sc])
    # 34,001 samples, 2 observers: about 1.2 ms per sample and observer in the pair search.
    assert 40 < plan.seconds < 200
    assert re.fullmatch(r"observability: about \d+ (s|min) of work expected \(peak memory about \d+ MiB\)",
                        resources.note(plan))
    assert resources.note(resources.estimate_observability([load_scenario(SCENARIOS / "perpendicular.yaml")])) is None


# ------------------------------------------------------ the estimates against measurements
def _benchmark():
    """benchmarks/bench_resources.py, whose measuring code (PEAK_CODE) the test shares."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_resources", ROOT / "benchmarks" / "bench_resources.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: Runs the command line, then writes the process's peak resident memory (VmHWM, bytes) to argv[1].
#: VmHWM belongs to the process's own address space: unlike ru_maxrss it does not
#: inherit the peak of the (large) test process the child was forked from.
PEAK_CODE = _benchmark().PEAK_CODE


def _peak_rss(args: list[str], scratch: Path) -> int:
    record = scratch / f"peak-{len(list(scratch.iterdir()))}"
    proc = subprocess.run([sys.executable, "-c", PEAK_CODE, str(record), *args], capture_output=True, text=True,
                          env={**os.environ, "MPLBACKEND": "Agg"}, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return int(record.read_text())


@pytest.mark.slow
def test_keep_runs_estimate_is_an_upper_bound_of_the_measured_peak(tmp_path):
    """The old check under-estimated --keep-runs 3.6-fold; the estimate now covers the measured growth."""
    from electroloc.scenario import load_scenario

    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.update(duration=2.5, dt=0.0025)
    data.pop("paper_reference")
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    runs = 150
    base = _peak_rss(["observe", str(path), "--runs", "2", "--keep-runs", "--out", str(tmp_path / "a")], tmp_path)
    peak = _peak_rss(["observe", str(path), "--runs", str(runs), "--keep-runs", "--out", str(tmp_path / "b")],
                     tmp_path)
    sc = load_scenario(path)
    estimate = resources.estimate_montecarlo([sc], runs, None, True).peak - resources.BASE_BYTES
    growth = peak - base
    assert growth > 50 * 2**20  # the runs table of 4 x 1,001 x 150 rows really was built
    assert growth <= estimate <= 3 * growth, (growth, estimate)


@pytest.mark.slow
def test_the_pair_search_in_blocks_finds_what_the_whole_grid_finds(monkeypatch):
    """Blocks of a few grid points (the memory bound) give the same starts and pairs, bit for bit."""
    from electroloc.observability import pairs
    from electroloc.observability.analysis import analyse
    from electroloc.scenario import load_scenario

    sc = load_scenario(SCENARIOS / "slalom.yaml")
    whole = analyse(sc)
    monkeypatch.setattr(pairs, "GRID_BLOCK_BYTES", 1)  # one grid point per block
    assert len(pairs.grid_blocks(24 * 48, 101, 3)) == 24 * 48
    blocked = analyse(sc, trajectory=whole.trajectory)
    for a, b in zip(whole.observers, blocked.observers):
        assert a.pairs == b.pairs


def test_limits_page_lists_every_documented_maximum():
    from electroloc.scenario.schema import BLOCKS

    text = (ROOT / "docs" / "limits.md").read_text(encoding="utf-8")
    missing = [f"{block}.{key.name}" for block, keys in BLOCKS.items() for key in keys
               if key.maximum is not None and f"`{key.name}`" not in text and f".{key.name}`" not in text]
    assert missing == []
    for figure in ("4 MiB", "40 levels", "200,000 values", "200 MiB", "2 GiB", "10^8 samples", "[1, 4]",
                   "[10^-4, 1]", "90 %", "ELECTROLOC_MEMORY"):
        assert figure in text, figure


def test_a_csv_log_of_short_cells_is_sized_by_its_cells(tmp_path):
    """`k,1,0,33` is 8 bytes for 4 cells: by size alone (12 per byte) the estimate fell 1.5-fold short."""
    log = tmp_path / "short.csv"
    log.write_text("# electroloc log v1\nt,V,psi_dot,I\n" + "".join(f"{k},1,0,33\n" for k in range(50_000)))
    need = resources.estimate_log(log).peak - resources.BASE_BYTES
    assert need == 50_002 * 4 * resources.LOG_PER_CSV_CELL > 12 * log.stat().st_size  # every line counts
