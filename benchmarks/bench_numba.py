"""Would a numba backend pay? The sensor code and the batch EKF, numpy against numba.

A numba backend would compile the same generated code electroloc already
has (the lambdified ``math`` source of the fused measurement and Jacobian,
from the compiled-code cache, :mod:`electroloc.sensor.compiled`) into one
loop over the runs, instead of numpy's one pass per operation with a
temporary array each. This script builds that kernel here, from the
cached source, and measures:

1. the fused sensor function alone at N = 10^3, 10^4, 10^5 states: numpy
   (``BoundSensor.fused``) against the numba kernel, and their largest
   relative difference;
2. the share of the batch EKF's time spent in the sensor function
   (diagonal scenario, O_fk,2, every sample filtered, no callback);
3. the batch EKF end to end with the numba kernel in place of numpy's
   sensor function: filter-steps per CPU second at N = 10^4 and 10^5, and
   the largest relative difference of the final estimates and covariances.

Times are CPU times of this process (``time.process_time``; both paths are
single-threaded), so that other jobs on a shared machine do not distort
them.

The decision rule (the issue's): ship ``electroloc[numba]`` only if the
EKF gains 2-3x and stays within 1e-12 of the numpy path. The script prints
the numbers and the verdict; it needs numba (``pip install numba``), which
electroloc itself does not depend on.

    python benchmarks/bench_numba.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import ast
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "diagonal.yaml"
SPEED_TARGET = 2.0
TOLERANCE = 1e-12


def numba_kernel(model, n_out: int):
    """``kernel(d, alpha, *arguments, out)``: the cached ``math`` source of the fused function in a numba loop."""
    import numba

    compiled = model._compiled
    record = compiled.payload["functions"]["fused_scalar"] if compiled.payload else None
    if record is None:
        raise SystemExit(f"{model.name}: no cached source (compiled-code cache off or not cacheable)")
    tree = ast.parse(record["source"])
    fn = tree.body[0]
    fn.name = "_point"
    for node in ast.walk(fn):
        if isinstance(node, ast.Return) and isinstance(node.value, ast.List):
            node.value = ast.Tuple(elts=node.value.elts, ctx=ast.Load())
    args = record["args"]
    lines = [ast.unparse(tree), "",
             f"def _kernel({', '.join(args)}, out):",
             f"    for i in range({args[0]}.shape[0]):",
             f"        r = _point({args[0]}[i], {args[1]}[i], {', '.join(args[2:])})"]
    lines += [f"        out[{j}, i] = r[{j}]" for j in range(n_out)]
    namespace = {name: getattr(__import__(mod), attr) for name, (mod, attr) in record["globals"].items()}
    exec("\n".join(lines), namespace)  # noqa: S102 - the cache's own generated code
    jit = numba.njit(cache=False, fastmath=False, error_model="numpy")
    namespace["_point"] = jit(namespace["_point"])
    return jit(namespace["_kernel"])


class NumbaFused:
    """A bound sensor's ``fused`` replaced by the numba kernel (same outputs: a list of rows)."""

    def __init__(self, bound, kernel, n_out):
        self.bound, self.kernel, self.n_out = bound, kernel, n_out

    def __call__(self, d, alpha):
        d = np.ascontiguousarray(d, dtype=np.float64)
        alpha = np.ascontiguousarray(alpha, dtype=np.float64)
        out = np.empty((self.n_out, d.shape[0]))
        self.kernel(d, alpha, *self.bound.arguments, out)
        return list(out)


#: CPU time of this process: both paths are single-threaded, and on a shared
#: machine other jobs stretch the wall time, not this.
clock = time.process_time


def best_time(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def rel_diff(a, b) -> float:
    """Largest elementwise relative difference."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = np.maximum(np.abs(b), np.finfo(float).tiny)
    return float(np.max(np.abs(a - b) / scale))


def row_diff(a, b) -> float:
    """Largest difference relative to the largest magnitude of its row (output)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = np.maximum(np.max(np.abs(b), axis=-1, keepdims=True), np.finfo(float).tiny)
    return float(np.max(np.abs(a - b) / scale))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    opts = parser.parse_args()
    try:
        import numba
    except ImportError:
        print("numba is not installed: pip install numba")
        return 2

    from electroloc import load_scenario, load_sensor
    from electroloc.montecarlo import noise_realisations
    from electroloc.observe import build_filter
    from electroloc.observers.base import run_filter
    from electroloc.simulate import simulate

    sc = load_scenario(SCENARIO)
    print(f"numba {numba.__version__}, numpy {np.__version__}, Python {sys.version.split()[0]}")
    print("\n1. the fused sensor function (measurement + Jacobian), CPU time, best of", opts.repeats)
    kernels = {}
    for name in ("two-spheres", "four-hemispheres"):
        model = load_sensor(name)
        bound = model.bind(sc.params)
        n_out = 3 * len(model.channels)
        t0 = time.perf_counter()
        kernel = numba_kernel(model, n_out)
        fused = NumbaFused(bound, kernel, n_out)
        fused(np.array([2.0]), np.array([0.3]))
        jit_s = time.perf_counter() - t0
        kernels[name] = (kernel, n_out)
        rng = np.random.default_rng(1)
        for n in (1_000, 10_000, 100_000):
            d, alpha = rng.uniform(0.6, 4.0, n), rng.uniform(-math.pi, math.pi, n)
            ref = np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), d.shape) for v in bound.fused(d, alpha)])
            got = np.stack(fused(d, alpha))
            # Timed at once, in this iteration (B023 cannot see that).
            t_np = best_time(lambda: bound.fused(d, alpha), opts.repeats)  # noqa: B023
            t_nb = best_time(lambda: fused(d, alpha), opts.repeats)  # noqa: B023
            print(f"  {name:17s} N = {n:6d}: numpy {t_np * 1e3:7.3f} ms, numba {t_nb * 1e3:7.3f} ms "
                  f"({t_np / t_nb:4.1f}x); largest difference {rel_diff(got, ref):.1e} elementwise, "
                  f"{row_diff(got, ref):.1e} of the output's scale")
        print(f"  {name:17s} numba compilation: {jit_s:.2f} s per process (cache=False)")

    print("\n2.-3. the batch EKF, diagonal O_fk,2, all 1,401 samples filtered, no callback")
    sim = simulate(sc)
    spec = next(o for o in sc.observers if o.sensor == "four-hemispheres")
    filt = build_filter(sc, spec)
    kernel, n_out = kernels[spec.sensor]
    ok = True
    for n in (10_000, 100_000):
        y = noise_realisations(sc, spec.sensor, sim.measurements[spec.sensor].clean, range(n))
        x0 = np.tile(spec.initial_estimates[0], (n, 1))
        start = np.zeros(n, dtype=int)
        sensor = filt.sensor
        spent = [0.0]
        numpy_fused = sensor.fused
        last = y.shape[0] - 1  # y itself is deleted at the end of the iteration (memory)

        # The two closures are used by the run_filter calls of this iteration only (B023 cannot see that).
        def timed(d, a):
            t0 = clock()
            out = numpy_fused(d, a)  # noqa: B023
            spent[0] += clock() - t0  # noqa: B023
            return out

        finals = {}

        def keep_last(k, state, active, diverged, tag=None):
            if k == last:  # noqa: B023
                finals[tag] = [np.array(v, dtype=np.float64) for v in state.components()[:5]]  # noqa: B023

        sensor.fused = timed
        t0 = clock()
        run_filter(filt, y, x0, spec.matrix("P0"), start, keep=False,
                   callback=lambda *a: keep_last(*a, tag="numpy"))
        t_np = clock() - t0
        share = spent[0] / t_np
        sensor.fused = NumbaFused(sensor, kernel, n_out)
        t0 = clock()
        run_filter(filt, y, x0, spec.matrix("P0"), start, keep=False,
                   callback=lambda *a: keep_last(*a, tag="numba"))
        t_nb = clock() - t0
        del sensor.fused  # back to the class's method
        diff = max(rel_diff(a, b) for a, b in zip(finals["numba"], finals["numpy"]))
        steps = n * y.shape[0]
        speedup = t_np / t_nb
        ok &= speedup >= SPEED_TARGET and diff <= TOLERANCE
        print(f"  N = {n:6d}: numpy {steps / t_np / 1e6:5.2f} M filter-steps/CPU-s ({t_np:5.1f} s, "
              f"{share:4.0%} of it in the sensor function); numba sensor {steps / t_nb / 1e6:5.2f} M/CPU-s "
              f"({t_nb:5.1f} s): {speedup:4.2f}x; final estimates differ by {diff:.1e} (relative)")
        del y
    verdict = "pays" if ok else "does NOT pay"
    print(f"\nverdict: a numba backend {verdict} (needs >= {SPEED_TARGET:g}x on the EKF and <= {TOLERANCE:g})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
