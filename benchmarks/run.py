"""``make bench``: time encircle against its baselines and write docs/performance.md.

Every workload runs in its own child process (``run.py --case NAME`` prints one
JSON line) so that its peak memory (max RSS) is its own; the children import this
tree's ``src`` and ``benchmarks`` (``PYTHONPATH``). Baselines run the same
model, dt and scenario: the NumPy reference simulator of
``benchmarks/numpy_reference.py`` and, for P1, ``scipy.integrate.solve_ivp``
with a hand-written right-hand side. Where a baseline would take hours or
tens of GiB it runs a shorter or smaller version and the table says
"extrapolated".

One workload alone: ``PYTHONPATH=src:. python -m benchmarks.run --case P1``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: What the timed children import: this tree's package and its ``benchmarks`` package.
CHILD_PATH = os.pathsep.join([str(ROOT / "src"), str(ROOT)])


#: Repetitions of the long workloads (P2, P3 sampled); the table shows the best and
#: the notes every run: on this shared virtual machine the same run varies by up to
#: a third from minute to minute.
REPEAT = 3


def _best(fn: Any, repeat: int = 5) -> float:
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------- workloads
def big_graph(n: int, degree: int = 4, seed: int = 0) -> list[list[Any]]:
    """A random digraph rooted at the target: vehicle i hears ``degree`` earlier nodes.

    Nodes are ranked by a random permutation; each vehicle receives from
    ``degree`` distinct nodes ranked before it (the target ranks first), so
    every vehicle is reachable from the target and the mean in-degree is
    ``degree`` (less for the first few).
    """
    rng = np.random.default_rng(seed)
    order = rng.permutation(n) + 1
    edges: list[list[Any]] = []
    for rank in range(n):
        i = int(order[rank])
        pool = rank + 1  # the target and the vehicles ranked before
        picks = rng.choice(pool, size=min(degree, pool), replace=False)
        for p in picks:
            edges.append(["target" if p == 0 else int(order[p - 1]), i])
    return edges


def cyclic_graph(n: int, degree: int = 4, leaders: float = 0.01, seed: int = 0) -> list[list[Any]]:
    """A random digraph with cycles: each vehicle hears ``degree`` distinct other vehicles
    drawn uniformly at random, and a random ``leaders`` fraction of them hear the target.

    Its giant strongly connected component holds almost every vehicle, so exact mode
    cannot factor M without fill (the iterative solve, ``encircle.kernels.iterative``).
    """
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n - 1, size=(n, degree))
    while True:
        s = np.sort(picks, axis=1)
        dup = (s[:, 1:] == s[:, :-1]).any(axis=1)
        if not dup.any():
            break
        picks[dup] = rng.integers(0, n - 1, size=(int(dup.sum()), degree))
    # Drawn from the n - 1 others: values at or above the vehicle's own index shift up.
    me = np.arange(n)[:, None]
    picks = picks + (picks >= me)
    heard = rng.choice(n, size=max(1, round(leaders * n)), replace=False)
    edges: list[list[Any]] = [["target", int(i) + 1] for i in np.sort(heard)]
    for i, j in zip(np.repeat(np.arange(n), degree).tolist(), picks.ravel().tolist(), strict=True):
        edges.append([j + 1, i + 1])
    return edges


def p3_scenario(mode: str, n: int, edges: list[list[Any]] | None = None) -> Any:
    """The P3 team of ``n`` vehicles on ``edges`` (default :func:`big_graph`)."""
    import encircle

    dt = 0.1 if mode == "sampled" else 0.01
    return encircle.load_scenario(
        {
            "duration": 1000 * dt,
            "dt": dt,
            "mode": mode,
            "sample_period": dt,
            "allow_unstable": True,
            "vehicles": {
                "count": n,
                "gain": 0.5,
                "initial_region": {"x": [-50, 50], "y": [-50, 50]},
            },
            "graph": {"edges": big_graph(n) if edges is None else edges, "undirected": False},
            "formation": {"radius": 20.0},
            "sensor": {"covariance": 0.0, "period": dt},
            # A point-mass workload: 100,000 vehicles on a 20 m circle overlap by the
            # million, and the body metrics would count them instead of timing the loop.
            "safety": {"body_metrics": False},
        }
    )


def case_p1() -> dict[str, Any]:
    import encircle
    from benchmarks.numpy_reference import simulate_reference
    from benchmarks.solve_ivp_baseline import solve_ivp_case

    sc = encircle.load_scenario("paper-sim-case1")
    t0 = time.perf_counter()
    encircle.simulate(sc)
    first = time.perf_counter() - t0
    ours = _best(lambda: encircle.simulate(sc), 7)
    ref = _best(lambda: simulate_reference(sc), 2)
    ivp = _best(lambda: solve_ivp_case(sc), 1)
    steps = round(sc.duration / sc.dt)
    return {
        "ours": ours,
        "first_call": first,
        "numpy": ref,
        "solve_ivp": ivp,
        "agent_steps": steps * sc.vehicles.count,
        "peak_mib": _peak_mib(),
    }


def case_p2(trials: int) -> dict[str, Any]:
    import encircle

    sc = encircle.load_scenario("paper-sim-case1")
    warm = sc.replace(duration=max(0.1, sc.sensor.period))
    encircle.simulate(warm, trials=4, record="metrics")
    runs = []
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        r = encircle.simulate(sc, trials=trials, record="metrics")
        runs.append(time.perf_counter() - t0)
    assert r.trials == trials
    steps = round(sc.duration / sc.dt)
    return {
        "ours": min(runs),
        "runs": runs,
        "agent_steps": steps * 6 * trials,
        "peak_mib": _peak_mib(),
    }


def case_p2_numpy(trials: int) -> dict[str, Any]:
    import encircle
    from benchmarks.numpy_reference import simulate_reference

    sc = encircle.load_scenario("paper-sim-case1")
    t0 = time.perf_counter()
    simulate_reference(sc, trials=trials)
    return {"numpy": time.perf_counter() - t0, "peak_mib": _peak_mib()}


def case_p3(mode: str, n: int, steps: int | None) -> dict[str, Any]:
    import encircle

    t0 = time.perf_counter()
    sc = p3_scenario(mode, n)
    if steps is not None:
        sc = sc.replace(duration=steps * sc.dt)
    setup = time.perf_counter() - t0
    warm = sc.replace(duration=2 * sc.dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        encircle.simulate(warm, record="metrics")
        runs = []
        for _ in range(REPEAT if mode == "sampled" else 1):
            t0 = time.perf_counter()
            encircle.simulate(sc, record="metrics")
            runs.append(time.perf_counter() - t0)
    k = round(sc.duration / sc.dt)
    return {
        "ours": min(runs),
        "runs": runs,
        "setup": setup,
        "agent_steps": k * n,
        "edges": sc.network.num_edges,
        "peak_mib": _peak_mib(),
    }


def case_p3_cyclic(n: int, steps: int) -> dict[str, Any]:
    """Exact mode on :func:`cyclic_graph` (the iterative solve of M U = q), ``steps`` steps."""
    import encircle

    t0 = time.perf_counter()
    sc = p3_scenario("exact", n, cyclic_graph(n))
    sc = sc.replace(duration=steps * sc.dt)
    setup = time.perf_counter() - t0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        encircle.simulate(sc.replace(duration=2 * sc.dt), record="metrics")
        t0 = time.perf_counter()
        encircle.simulate(sc, record="metrics")
        ours = time.perf_counter() - t0
    return {
        "ours": ours,
        "setup": setup,
        "vehicles": n,
        "steps": steps,
        "agent_steps": steps * n,
        "edges": sc.network.num_edges,
        "peak_mib": _peak_mib(),
    }


def case_p3_numpy(mode: str, n: int, steps: int) -> dict[str, Any]:
    from benchmarks.numpy_reference import simulate_reference

    sc = p3_scenario(mode, n)
    sc = sc.replace(duration=steps * sc.dt)
    t0 = time.perf_counter()
    simulate_reference(sc)
    return {"numpy": time.perf_counter() - t0, "peak_mib": _peak_mib()}


def case_check_large() -> dict[str, Any]:
    """``encircle check`` on a 10,000-vehicle ring with 100 leaders, sampled (a child process)."""
    from benchmarks.check_large import measure

    return measure(10_000, 100)


#: Repetitions of each safety workload, the filter off and on interleaved.
SAFETY_REPEAT = 3


def _one_thread() -> None:
    """One Numba thread for the safety workloads (set before numba is imported): they
    are judged by process CPU time, which with more threads would also count the
    threads' waiting."""
    os.environ["NUMBA_NUM_THREADS"] = "1"


def _safety_on_off(off: Any, trials: int, repeat: int = SAFETY_REPEAT) -> dict[str, Any]:
    """Time ``simulate(record='metrics')`` with the safety filter off and on, interleaved.

    The two runs alternate ``repeat`` times (the load of a shared machine drifts);
    each is warmed up first on a short run. Each run is timed by process CPU time
    (``time.process_time``; one Numba thread, :func:`_one_thread`) and by wall time.
    Returns the best CPU time of each (``off``, ``on``), the best wall times, every
    run, and the worst trial's colliding pairs.
    """
    import numba

    import encircle

    scenarios = {"off": off, "on": off.replace(**{"safety.enabled": True})}
    cpu: dict[str, list[float]] = {name: [] for name in scenarios}
    wall: dict[str, list[float]] = {name: [] for name in scenarios}
    metrics: dict[str, Any] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for sc in scenarios.values():
            warm = sc.replace(duration=max(2 * sc.dt, sc.sensor.period))
            encircle.simulate(warm, trials=min(trials, 4), record="metrics")
        for _ in range(repeat):
            for name, sc in scenarios.items():
                c0 = time.process_time()
                t0 = time.perf_counter()
                metrics[name] = encircle.simulate(sc, trials=trials, record="metrics").metrics
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
    return {
        "off": min(cpu["off"]),
        "on": min(cpu["on"]),
        "wall_off": min(wall["off"]),
        "wall_on": min(wall["on"]),
        "runs": cpu,
        "wall_runs": wall,
        "threads": numba.get_num_threads(),
        "collisions_off": metrics["off"]["collisions"],
        "collisions_on": metrics["on"]["collisions"],
        "peak_mib": _peak_mib(),
    }


def case_safety_mc(trials: int, repeat: int = SAFETY_REPEAT) -> dict[str, Any]:
    """Case 1 Monte Carlo (record='metrics') with the safety filter and without."""
    _one_thread()
    import encircle

    off = encircle.load_scenario("paper-sim-case1")
    return {"trials": trials, **_safety_on_off(off, trials, repeat)}


def safety_large_scenario(n: int, ticks: int, start: str = "slots") -> Any:
    """The P3 sampled team of ``n`` vehicles on the smallest circle the safety rule takes, x 1.25.

    ``start="slots"``: both runs keep the same speed limits (1 m/s, 1 rad/s, as a small
    robot has) and start near their places on the circle (each body within 5 % of the
    spacing of its slot, heading along the circle), so that with the filter off and on
    the team does the same work: enclosing, each vehicle among the neighbours it senses.
    ``start="spread"``: the starts spread over a square with room for the safe-start
    draws (about 9 m^2 per vehicle) and no speed limit, so the filter-off team reaches
    its circle in a few ticks while the filter's own caps (``safety.sampled_form``) keep
    the filtered team travelling for the whole run: the two runs then do different
    work, and the ratio measures that as much as the filter.
    Unlike P3 it keeps the body metrics (the filter needs them on, and the filter-off run
    is timed with them too).
    """
    sc = p3_scenario("sampled", n)
    half = 1.5 * math.sqrt(n)
    sc = sc.replace(
        **{
            "duration": ticks * sc.dt,
            "vehicles.initial_region": {"x": [-half, half], "y": [-half, half]},
            "safety.body_metrics": True,
        }
    )
    if start == "slots":
        sc = sc.replace(**{"vehicles.v_max": 1.0, "vehicles.omega_max": 1.0})
    rep = sc.safety_feasibility()
    radius = 1.25 * float(rep["distance"]) / (2.0 * math.sin(math.pi / n))
    sc = sc.replace(**{"formation.radius": radius})
    if start == "spread":
        return sc
    rng = np.random.default_rng(3)
    angle = 2.0 * np.pi * np.arange(n) / n
    spacing = 2.0 * radius * math.sin(math.pi / n)
    r = radius + 0.05 * spacing * rng.uniform(-1.0, 1.0, n)
    a = angle + 0.05 * (spacing / radius) * rng.uniform(-1.0, 1.0, n)
    poses = np.column_stack([r * np.cos(a), r * np.sin(a), a + 0.5 * np.pi])
    return sc.replace(**{"vehicles.initial_region": None, "vehicles.initial_poses": poses.tolist()})


def case_safety_large(
    n: int, ticks: int, repeat: int = SAFETY_REPEAT, start: str = "slots"
) -> dict[str, Any]:
    """A sampled team of ``n`` vehicles, ``ticks`` ticks, record='metrics': safety on and off."""
    _one_thread()
    off = safety_large_scenario(n, ticks, start)
    return {"vehicles": n, "ticks": ticks, "radius": off.formation.radius,
            **_safety_on_off(off, 1, repeat)}  # fmt: skip


def case_ceiling() -> dict[str, Any]:
    """Measured memory bandwidth (copy) and sin+cos throughput, one and all cores."""
    import numba

    a = np.ones(2**26)  # 512 MiB
    b = np.empty_like(a)
    copy = _best(lambda: np.copyto(b, a), 3)
    bandwidth = 2 * a.nbytes / copy  # read + write

    @numba.njit(parallel=True, cache=False)
    def sincos(x: np.ndarray) -> float:
        s = 0.0
        for i in numba.prange(x.size):
            s += math.sin(x[i]) + math.cos(x[i])
        return s

    x = np.random.default_rng(0).uniform(-10, 10, 2**24)
    sincos(x[:10])
    t = _best(lambda: sincos(x), 3)
    return {"bandwidth": bandwidth, "sincos_per_s": x.size / t, "threads": numba.get_num_threads()}


def case_startup() -> dict[str, Any]:
    exe = sys.executable
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    # Import time varies from process to process: report the median of several.
    probe = "import time; t = time.perf_counter(); import encircle; print(time.perf_counter() - t)"
    samples = sorted(
        float(subprocess.run([exe, "-c", probe], capture_output=True, text=True, env=env,
                             check=True).stdout)
        for _ in range(9)
    )  # fmt: skip
    import_s = samples[len(samples) // 2]
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as outdir:
        env["NUMBA_CACHE_DIR"] = cache
        cmd = [exe, "-m", "encircle.cli", "run", "paper-sim-case1", "--out", outdir, "-q",
               "--no-plots", "--overwrite"]  # fmt: skip
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True)
        warm = time.perf_counter() - t0
    return {"import": import_s, "cold": cold, "warm": warm}


def _compile_all(jobs: int, cache: str | None) -> float:
    """Wall time of ``encircle compile --jobs JOBS -q`` (every preset with a full record
    and with the metrics, and both modes on the vehicle schedule), into ``cache`` (the
    default cache when None)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    cmd = [sys.executable, "-m", "encircle.cli", "compile", "--jobs", str(jobs), "-q"]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def case_compile() -> dict[str, Any]:
    """``encircle compile`` from an empty Numba cache: in one worker process per core,
    and in one process (the jobs one after the other)."""
    with tempfile.TemporaryDirectory() as cache:
        parallel = _compile_all(os.cpu_count() or 1, cache)
    with tempfile.TemporaryDirectory() as cache:
        serial = _compile_all(1, cache)
    # The same into the default cache, so that P1's first call loads cached kernels.
    _compile_all(os.cpu_count() or 1, None)
    return {"compile": parallel, "serial": serial, "processes": os.cpu_count() or 1}


CASES = {
    "compile": case_compile,
    "P1": case_p1,
    "P2": lambda: case_p2(10_000),
    "P2-numpy": lambda: case_p2_numpy(100),
    "P3-sampled": lambda: case_p3("sampled", 100_000, None),
    "P3-exact": lambda: case_p3("exact", 100_000, None),
    "P3-exact-cyclic": lambda: case_p3_cyclic(100_000, 1000),
    "P3-sampled-numpy": lambda: case_p3_numpy("sampled", 100_000, 10),
    "P3-exact-numpy": lambda: case_p3_numpy("exact", 100_000, 5),
    "ceiling": case_ceiling,
    "startup": case_startup,
    "check-large": case_check_large,
    "safety-P2": lambda: case_safety_mc(10_000),
    "safety-large": lambda: case_safety_large(10_000, 1000),
    "safety-large-spread": lambda: case_safety_large(10_000, 1000, start="spread"),
}


#: The section of docs/performance.md on how the compiled step is organised.
KERNEL_STRUCTURE = """## Kernel structure

The step is compiled by Numba in `encircle.kernels` (its package docstring maps
each phase to the paper's equations):

- `phases.py`: the per-vehicle phases (virtual points (6), enclosing positions
  (16)/(25)-(26), leader estimates (32)/(35)/(12), the right-hand side q of MU = q,
  the solves, the unicycle inputs (10) and saturation, the speed statistic, the
  derivative, the arc, the tick update, the record and the metrics), each for the
  vehicles `lo <= i < hi`. Both schedules call the same phases, so they compute the
  same numbers.
- `rk4.py`: the Butcher tableau of classical RK4 as data, the stage update and the
  combination. Each schedule's exact step runs the tableau as one loop over the four
  stages with one copy of its command (the first stage's command is also the one the
  step records), so the compiled step holds the command once.
- `trials.py`: parallel across trials (Python threads, one per Numba thread, each
  running a compiled loop over a block of trials with the GIL released); a trial's
  step calls each phase once over all its vehicles (small teams stay in cache).
  `vehicles.py`: one trial after another, each phase a parallel sweep over blocks of
  2048 vehicles, one small parallel function per sweep; a sampled tick fuses the
  sweeps that read only the vehicle's own values of the sweep before (four sweeps
  instead of nine).
- `structures.py`: the constants (one `Model` of flat groups: law, formation,
  filter, solver, and the sparse matrices in compressed rows beside them; a Numba
  parallel loop takes a tuple's fields one by one and refuses a field that is a
  tuple, so parallel loops receive the groups, never the `Model`), the
  time-dependent inputs, the outputs, and the row layouts, derived from
  `encircle.layout`. `build.py`: all of these from a run's `Plan`.

What keeps it fast: the step kernels run without Numba's reference counting
(`_nrt=False`); the phases are `forceinline=True` (LLVM's `alwaysinline`, so the
compiled step makes no call to them: with the phases' short argument lists LLVM's
own cost model left most as calls, 22 % slower on P1 and 40 % on P2);
`inline="always"` (Numba's IR inlining) only on the phases LLVM had left as calls
before (the enclosing positions, the leader estimates, the speed statistic, the
metrics' reductions, the RK4 combination) and on both schedules' command and
observation (each mode's kernel holds its step's body itself: Numba's IR inlining of
a function that has inlined others measured 2 s of Case 1's 7 s compile).

What keeps the compile short: a run compiles only what it uses. Each schedule has one
kernel per mode, and the kernels take the run's `Features` (`structures.py`: the
safety filter, the body metrics, a changing or fixed team, the dense, sparse or
iterative solve, the Kalman estimates, the record, the metrics) as arguments that
are True or None; Numba's dead-branch pruning removes every branch under a None flag
before it types the function, so each combination is one signature, compiled once
and cached. And no
compiled parallel loop holds the trial step: Numba optimises a parallel loop's body
again in the loop's function and in every function above it (its IR is linked into
each caller and optimised anew), which more than doubled the compile (Case 1: 149 s, of
which the step itself took 71 s, before the flags), so the trial
schedule runs its blocks of trials on Python threads instead.
Every kernel's Numba cache is stamped with all the kernels' sources and
`encircle/layout.py`, so editing any of them recompiles every kernel.
"""


#: Baselines that may not finish get this many seconds.
TIMEOUTS = {"P3-exact-numpy": 300.0}


def child(name: str) -> dict[str, Any]:
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--case", name],
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": CHILD_PATH},
            check=False,
            timeout=TIMEOUTS.get(name),
        )
    except subprocess.TimeoutExpired:
        return {"numpy": None, "timeout": TIMEOUTS[name]}
    if out.returncode != 0:
        print(out.stderr, file=sys.stderr)
        raise SystemExit(f"benchmark {name} failed")
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def machine() -> str:
    import numba
    import scipy

    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu}, {os.cpu_count()} logical cores, {mem:.0f} GiB RAM; {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, NumPy {np.__version__}, "
        f"SciPy {scipy.__version__}, Numba {numba.__version__}"
    )


def _targets(p1: dict[str, Any], p2: dict[str, Any], results: dict[str, Any]) -> str:
    s = results["startup"]
    ps, pe, pc = results["P3-sampled"], results["P3-exact"], results["P3-exact-cyclic"]
    c, sm, sl = results["check-large"], results["safety-P2"], results["safety-large"]
    cm = results["compile"]
    checks = [
        ("P1 <= 20 ms", p1["ours"] <= 0.02, f"{1e3 * p1['ours']:.1f} ms"),
        (
            "P1 >= 50x NumPy",
            p1["numpy"] / p1["ours"] >= 50,
            f"{p1['numpy'] / p1['ours']:.0f}x",
        ),
        ("P2 <= 30 s", p2["ours"] <= 30, f"{p2['ours']:.1f} s, peak {p2['peak_mib']:.0f} MiB"),
        ("P3 sampled <= 10 s", ps["ours"] <= 10, f"{ps['ours']:.1f} s"),
        ("P3 exact <= 60 s", pe["ours"] <= 60, f"{pe['ours']:.1f} s"),
        (
            "P3 exact on a graph with cycles <= 120 s",
            pc["ours"] <= 120,
            f"{pc['ours']:.1f} s, peak {pc['peak_mib']:.0f} MiB",
        ),
        ("import <= 0.3 s", s["import"] <= 0.3, f"{s['import']:.3f} s"),
        (
            "first run, empty Numba cache (`encircle run paper-sim-case1 --no-plots -q`) <= 10 s",
            s["cold"] <= 10,
            f"{s['cold']:.1f} s",
        ),
        (
            "every preset's kernels and both modes' vehicle-schedule kernels, empty cache "
            "(`encircle compile`) <= 45 s",
            cm["compile"] <= 45,
            f"{cm['compile']:.1f} s with {cm['processes']} processes ({cm['serial']:.1f} s in one)",
        ),
        (
            "one Case 1 simulate() call, warm <= 3 ms",
            p1["ours"] <= 0.003,
            f"{1e3 * p1['ours']:.2f} ms",
        ),
        ("P2 <= 15 s (2e7 agent-steps/s)", p2["ours"] <= 15, f"{p2['ours']:.1f} s"),
        ("P3 sampled <= 5 s", ps["ours"] <= 5, f"{ps['ours']:.1f} s"),
        (
            "check of a 10,000-vehicle sampled ring <= 10 s",
            c["exit_code"] == 0 and c["seconds"] <= 10,
            f"{c['seconds']:.1f} s, exit {c['exit_code']}, spectral radius "
            f"{c['sampled_spectral_radius']}",
        ),
        (
            "Case 1 Monte Carlo with safety <= 1.5x without (process CPU time, 1 thread)",
            sm["on"] <= 1.5 * sm["off"],
            f"{sm['on'] / sm['off']:.2f}x ({sm['on']:.1f} s vs {sm['off']:.1f} s, "
            f"{sm['trials']:,} trials)",
        ),
        (
            "10,000-vehicle sampled team with safety <= 2x without (process CPU time, 1 thread)",
            sl["on"] <= 2 * sl["off"],
            f"{sl['on'] / sl['off']:.2f}x ({sl['on']:.1f} s vs {sl['off']:.1f} s, "
            f"{sl['ticks']:,} ticks, radius {sl['radius']:.0f} m)",
        ),
    ]
    lines = [f"- {name}: {'met' if ok else 'MISSED'} ({value})" for name, ok, value in checks]
    runs = ", ".join(f"{t:.1f}" for t in p2["runs"])
    runs3 = ", ".join(f"{t:.1f}" for t in ps["runs"])
    lines.append(f"- Every run (s): P2 {runs}; P3 sampled {runs3}; the table keeps the best.")
    spread = results["safety-large-spread"]
    for name, r in (
        ("Case 1 Monte Carlo", sm),
        ("10,000-vehicle team", sl),
        ("10,000-vehicle team from spread starts, no speed limit", spread),
    ):
        lines.append(
            f"- Safety, {name}: every run (process CPU s, interleaved, {r['threads']} Numba "
            f"thread) off {', '.join(f'{t:.1f}' for t in r['runs']['off'])}, on "
            f"{', '.join(f'{t:.1f}' for t in r['runs']['on'])}; best wall time "
            f"{r['wall_off']:.1f} s off, {r['wall_on']:.1f} s on ({r['on'] / r['off']:.2f}x); "
            "colliding pairs (worst "
            f"trial) {r['collisions_off']:.0f} off, {r['collisions_on']:.0f} on."
        )
    lines.append(
        "- What the speed came from (found with a sampling profiler, `perf record -e "
        "cpu-clock`, the compiled code's hot addresses disassembled in the live process): "
        "the kernels run without Numba's reference counting (each array view and each "
        "inlined call passing the constants tuple had cost atomic increments and "
        "decrements, about a tenth of the step), the phases LLVM had left as calls are "
        "inlined, the saturation's two quotients (computed on every vehicle because the "
        "compiler speculated them) moved to a pass that runs only when a limit is set, "
        "the target's heading cosine/sine and the virtual-target offset are computed once"
        " per time point, the metrics' bearings only where they are used, the sampled "
        "arc takes one sine-cosine pair, a sampled tick of the vehicle schedule "
        "fuses its independent sweeps (four instead of nine), and the fixed circle's "
        "sampled law reads each in-neighbour's r_hat and held input from one packed row "
        "(one cache line per link instead of four rows: the sums had been a third of "
        "P3's sampled tick, stalled on those loads), and every heading's and half-angle's "
        "sine and cosine come from `encircle.trig` (a reduction by pi/2 and fdlibm's "
        "polynomials, the same bits in NumPy and in the kernels) in a loop with no call, "
        "which vectorises, the rare headings that need the C library's redone in a second "
        "loop (the library's `sincos` per vehicle had been 34 % of P3's sampled tick). "
        "For small teams in exact mode: "
        "M U = q solved in closed form, U = R' - (M^-1 K M) r_hat + (M^-1 B) c (-k r_hat "
        "plus the leaders' terms for a common gain: no q, no neighbour sums, no N x N "
        "product), so that a fixed circle's command is one loop over the vehicles; the "
        "later RK4 stages turn the step's heading cosine and sine by the stage's small "
        "increment (fdlibm's polynomials) instead of calling sincos, which had been a "
        "fifth of Case 1's time, and a step's first stage turns the last step's (sincos "
        "every 16th step); the filter's measurement term once per step; omega of "
        "(10) times 1 / alpha (the division's latency was on every command's path); the "
        "record allocated unfilled (the kernel writes every entry); every vehicle's "
        "heading in a pass of its own before the fixed circle's command (no branch per "
        "vehicle: the turns that are not small are redone after it), and RK4's "
        "combination as one flat loop over the vehicles' state (about 5 % of Case 1 "
        "together)."
    )
    return "\n".join(lines)


def main() -> None:
    results = {}
    for name in CASES:
        results[name] = child(name)
        print(name, results[name], flush=True)
    ceil = results["ceiling"]
    # Lower bound of transcendental work per agent-step: exact RK4 needs one sin/cos
    # pair of the heading per stage (4); the sampled mode one pair for the command's
    # heading and one for the arc's half-angle (the metrics' bearings are needed only
    # on a fraction of the steps). Memory: the state (7 doubles) read and written per
    # stage, plus the neighbours' reads (4 edges x 2 doubles) for the two sweeps that
    # need them.
    trans = {"exact": 4, "sampled": 2}
    bytes_per = {"exact": 4 * (2 * 7 * 8 + 2 * 4 * 2 * 8), "sampled": 2 * 7 * 8 + 2 * 4 * 2 * 8}

    def ceiling(mode: str, cached: bool) -> float:
        tr = ceil["sincos_per_s"] / trans[mode]
        return tr if cached else min(tr, ceil["bandwidth"] / bytes_per[mode])

    p1, p2 = results["P1"], results["P2"]
    p2n = results["P2-numpy"]["numpy"] * 100  # 100 trials -> 10,000
    rows: list[tuple[str, float, float, str, Any, Any, Any]] = [
        (
            "P1 paper-sim-case1, 1 trial, filter + noise, full record",
            p1["ours"],
            p1["numpy"],
            "",
            p1["agent_steps"],
            ceiling("exact", True),
            p1["peak_mib"],
        ),
        (
            "P1 same, scipy solve_ivp (RK45) baseline",
            p1["ours"],
            p1["solve_ivp"],
            "",
            p1["agent_steps"],
            ceiling("exact", True),
            None,
        ),
        (
            "P2 paper-sim-case1, 10,000 trials, record='metrics'",
            p2["ours"],
            p2n,
            "x100 extrapolated from 100 trials",
            p2["agent_steps"],
            ceiling("exact", True),
            p2["peak_mib"],
        ),
    ]
    for mode, k in (("sampled", 10), ("exact", 5)):
        r = results[f"P3-{mode}"]
        raw = results[f"P3-{mode}-numpy"]
        if raw["numpy"] is None:
            base = math.nan
            note = f"did not finish {k} steps in {raw['timeout']:.0f} s (SuperLU factor of M)"
        else:
            base = raw["numpy"] * 1000 / k
            note = f"extrapolated from {k} steps"
        rows.append(
            (
                f"P3 N=100,000, E={r['edges']:,}, {mode}, 1,000 "
                f"{'ticks' if mode == 'sampled' else 'RK4 steps'}, record='metrics'",
                r["ours"],
                base,
                note,
                r["agent_steps"],
                ceiling(mode, False),
                r["peak_mib"],
            )
        )
    pc = results["P3-exact-cyclic"]
    rows.append(
        (
            f"P3 N=100,000, E={pc['edges']:,}, exact, random digraph with cycles (4 random "
            "in-links, 1 % hear the target), 1,000 RK4 steps, record='metrics'",
            pc["ours"],
            math.nan,
            "",
            pc["agent_steps"],
            ceiling("exact", False),
            pc["peak_mib"],
        )
    )
    lines = [
        "| workload | encircle (s) | baseline (s) | ratio | agent-steps/s | ceiling | "
        "% of ceiling | peak MiB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    s = results["startup"]
    rows.append(
        (
            "Cold start: `encircle run paper-sim-case1 --no-plots -q`, empty Numba cache "
            "(its kernels compile; target 10 s)",
            s["cold"],
            math.nan,
            "",
            None,
            None,
            None,
        )
    )
    for name, ours, base, note, steps, cap, peak in rows:
        base_s = ("-" if math.isnan(base) else f"{base:.3g}") + (f" ({note})" if note else "")
        ratio = "-" if math.isnan(base) else f"{base / ours:.0f}x"
        peak_s = f"{peak:.0f}" if peak is not None else ""
        if steps is None or cap is None:  # not a stepping workload: no rate, no ceiling
            rate_s, cap_s, share = "-", "-", "-"
        else:
            rate = steps / ours
            rate_s, cap_s, share = f"{rate:.3g}", f"{cap:.3g}", f"{100 * rate / cap:.1f}%"
        lines.append(
            f"| {name} | {ours:.4g} | {base_s} | {ratio} | {rate_s} | {cap_s} | {share} | "
            f"{peak_s} |"
        )
    table = "\n".join(lines)
    text = f"""# Performance

Measured by `make bench` (`benchmarks/run.py`) on: {machine()}.
Numba threads: {ceil["threads"]}.

{table}

Start-up: `import encircle` {s["import"]:.3f} s (median of 9 fresh processes).
`encircle run paper-sim-case1 --no-plots -q` takes {s["cold"]:.1f} s in a cold process (empty
Numba cache: the kernels compile) and {s["warm"]:.2f} s warm (cached kernels, plus xarray, the
netCDF file and the analysis written to metrics.json).

P1 first call in a warm-cache process (includes loading the cached kernels):
{p1["first_call"]:.3f} s. A run compiles only the kernels of the features it uses (each
combination once, then cached). `encircle compile` compiles ahead every preset with a full
record and with the metrics, and both modes on the vehicle schedule: from an empty cache it
took {results["compile"]["compile"]:.1f} s with {results["compile"]["processes"]} worker
processes, and {results["compile"]["serial"]:.1f} s in one. Every timed workload runs a short
warm-up of its own first, so no timed figure and no peak-memory figure includes
compilation.

## Ceiling

Measured here: memory bandwidth {ceil["bandwidth"] / 1e9:.1f} GB/s (NumPy copy of 512 MiB,
read + write), sin+cos throughput {ceil["sincos_per_s"] / 1e6:.0f} M pairs/s on all threads.
The ceiling column divides these by a lower bound of the work per agent-step: exact mode 4
sin/cos pairs (the heading at four RK4 stages) and {bytes_per["exact"]} bytes of state and
neighbour traffic; sampled mode 2 pairs (the command's heading, the arc's half-angle) and
{bytes_per["sampled"]} bytes. Small teams (P1, P2) live in cache, so only the transcendental
bound applies; P3 takes the smaller of the two bounds. The exact-mode bound counts a library
pair per RK4 stage, as a straightforward RK4 takes; the kernels take one every 16th step and
turn the cosine and sine by two short polynomials at every other stage (`kernels/trig.py`), so
the exact rows' share of the ceiling overstates how close they are to what this machine could
do.

## Speed targets

{_targets(p1, p2, results)}

## Notes

- Baselines run the same scenario, model and dt in the same way (one process each).
  The NumPy baseline is `benchmarks/numpy_reference.py`, the best plain NumPy version
  of the same loop that we know: one step at a time, vectorised over trials and
  vehicles (no Python loop over either), dense operators and a precomputed inverse of
  M up to 1,000 vehicles (scipy.sparse and SuperLU beyond), the filter on the leaders'
  rows of the (T, N, 2) arrays, one cosine and sine of the heading per evaluation.
  Where its full run would take too long (P2, P3) it runs fewer trials or steps and
  the time is scaled linearly, as the table says.
- The P3 graph is a random digraph rooted at the target in which each vehicle hears
  four nodes ranked before it in a random order (`big_graph` in `benchmarks/run.py`). It
  is acyclic, so exact mode factors M without fill (topological order). A random
  digraph with cycles has a giant strongly connected component whose sparse LU fills
  in badly: measured with SciPy's SuperLU at N = 10,000 and mean in-degree 4, the
  factors hold about 12 million nonzeros and factoring takes about 25 s; at
  N = 100,000 it does not fit. So beyond 2,000 vehicles (`SPARSE_LU_LIMIT`; at 2,000
  SuperLU's factors of such a graph hold 0.7 million nonzeros, 70 times M's, and grow
  as N^2; up to it they stay, and so do the numbers of existing runs; beyond it too
  when M's envelope in reverse Cuthill-McKee order holds at most 20 entries per entry of
  M, `ENVELOPE_LIMIT`, as on a ring) exact mode on a graph with cycles solves M U = q
  iteratively at every RK4 stage
  (`encircle.kernels.iterative`): restarted GMRES(20) on the planar system
  M (U_x + i U_y) = q_x + i q_y, preconditioned by symmetric Gauss-Seidel in a
  numbering where the strongly connected components come in topological order
  (applied by Eisenstat's trick, one pass over M an iteration), started from a linear
  extrapolation in time of the earlier stages' solutions, until the relative residual
  ||q - M U||_2 <= 1e-8 ||q||_2 (`SOLVE_TOLERANCE`; each input is then within
  ||M^-1||_inf 1e-8 ||q||_2 of the direct solve's). Why 1e-8: on `cyclic_graph` at
  N = 2,000 (2 s) the positions part from the direct solve's by 9e-5 m, a thousandth
  of RK4's own error at dt = 0.01 s (0.12 m between dt and dt / 2); at N = 10,000 a
  solve takes 4 iterations on average (8 at 1e-10). Memory is linear in N (26 complex
  vectors of N per trial, and M). A solve that has not converged after 400 iterations
  stops the run with a message naming the strongly connected component that receives
  the fewest links from outside itself per vehicle (what makes M nearly singular).
  The "random digraph with cycles" row (`cyclic_graph` in `benchmarks/run.py`): each
  vehicle hears 4 other vehicles drawn uniformly at random, and 1 % of them, drawn at
  random, hear the target.
- P3 is a point-mass workload: its 100,000 vehicles end on a 20 m circle, a few
  millimetres apart, so it runs with `safety.body_metrics = false` (the body metrics
  would visit every overlapping pair at every step). The safety rows time a team on a
  circle large enough for its bodies.
- Above 20,000 vehicles the sampled-mode stability check (an Arnoldi iteration on the
  2N x 2N tick map) is skipped with a warning.

{KERNEL_STRUCTURE}"""
    (ROOT / "docs").mkdir(exist_ok=True)
    target = ROOT / "docs" / "performance.md"
    # The runtime's latency section is written by benchmarks/runtime_latency.py: keep it.
    old = target.read_text(encoding="utf-8") if target.exists() else ""
    if "\n## Runtime" in old:
        text = text.rstrip() + "\n\n" + old[old.index("\n## Runtime") + 1 :]
    target.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--case", choices=sorted(CASES))
    args = parser.parse_args()
    if args.case:
        print(json.dumps(CASES[args.case]()))
    else:
        main()
