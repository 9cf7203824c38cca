"""The compiled step kernels (encircle.kernels) through simulate().

Groups: agreement with the NumPy reference simulator kept in benchmarks/ (a
package: ``python -m pytest`` from the repository root imports it); the kernels'
layouts and cache stamp;
mathematical properties of the compiled path; independence of threads,
schedules and trial grouping; recording modes; failure detection.
Durations are short and the scenarios share compiled signatures, so the
suite pays Numba's compile time once per schedule.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numba
import numpy as np
import pytest
from benchmarks.numpy_reference import simulate_reference
from hypothesis import given, settings
from hypothesis import strategies as st

import encircle
from encircle.metrics import summary_metrics
from encircle.results import QUANTILES, VEHICLE_VARS
from encircle.targets import CallableTarget


def _same(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=0, atol=atol)


def _ring(n: int, leaders: list[int]) -> list[list[Any]]:
    edges: list[list[Any]] = [["target", i] for i in leaders]
    return edges + [[i, i % n + 1] for i in range(1, n + 1)]


@st.composite
def scenarios(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(3, 7))
    leaders = sorted(draw(st.sets(st.integers(1, n), min_size=1, max_size=n)))
    mode = draw(st.sampled_from(["exact", "sampled"]))
    gains = [draw(st.floats(0.3, 1.5)) for _ in range(n)]
    sc: dict[str, Any] = {
        "duration": 1.2,
        "dt": 0.02,
        "mode": mode,
        "sample_period": 0.04,
        "allow_unstable": True,
        "seed": draw(st.integers(0, 1000)),
        "vehicles": {"count": n, "gain": gains, "offset": [draw(st.floats(0.1, 0.4)), 0.05]},
        "graph": {"edges": _ring(n, leaders), "undirected": True},
        "filter": {
            "enabled": draw(st.booleans()),
            "gain": 2.0,
            "target_velocity": draw(st.sampled_from(["measured", "filter", "estimated"])),
        },
        "sensor": {"covariance": draw(st.sampled_from([0.0, 0.01])), "period": 0.04},
        "formation": {
            "kind": draw(st.sampled_from(["circle", "speed-adaptive"])),
            "heading_rule": draw(st.sampled_from(["mean", "sum", "reference"])),
            "speed_rule": draw(st.sampled_from(["mean", "sum", "reference"])),
            "rate": draw(st.sampled_from(["filtered", "zero"])),
        },
        "target": draw(
            st.sampled_from(
                [
                    {"motion": "line", "speed": 0.1, "heading": 0.3},
                    {"motion": "circle", "radius": 3.0, "speed": 0.2},
                    {"motion": "ramp", "acceleration": 0.05},
                ]
            )
        ),
    }
    if sc["filter"]["target_velocity"] == "estimated":
        # The estimated heading is not used in (25)-(26): the mode takes the circle only.
        sc["formation"]["kind"] = "circle"
    if draw(st.booleans()):
        sc["vehicles"]["v_max"] = 0.5
        sc["vehicles"]["omega_max"] = 1.5
    return sc


# ------------------------------------------------------------ reference values
@settings(max_examples=12, deadline=None)
@given(scenarios())
def test_agrees_with_numpy_reference(sc: dict[str, Any]) -> None:
    fm = sc["formation"]
    if fm["kind"] == "speed-adaptive" and (fm["heading_rule"], fm["speed_rule"]) != (
        "reference",
        "reference",
    ):
        # The body readings of (25)-(26) make the team spin (docs/paper-notes.md):
        # a chaotic loop that grows round-off about tenfold every 0.08 s (measured), so two
        # correct implementations part after about half a second. Compare before that.
        sc = {**sc, "duration": 0.4}
    ours = encircle.simulate(sc, trials=2)
    ref = simulate_reference(sc, trials=2)
    np.testing.assert_array_equal(ours.time, ref.time)
    for name in ours.data:
        # 1e-9 of the values' size: round-off grows with the numbers (positions of
        # ~100 m agree to ~1e-12 relative, not to 1e-9 absolute).
        _same(ours.data[name], ref.data[name], 1e-9 * _size(ref.data[name]))


def _size(values: np.ndarray) -> float:
    """The size of an array's values, at least 1: its largest finite magnitude."""
    finite = np.abs(values[np.isfinite(values)])
    return max(1.0, float(finite.max())) if finite.size else 1.0


@pytest.mark.parametrize(
    "edges",
    [
        # cyclic: the sparse LU path of SuperLU
        lambda n: _ring(n, [1, 2]),
        # acyclic: the topological (fill-free) path
        lambda n: [["target", 1], *[[i, i + 1] for i in range(1, n)], [1, 3]],
    ],
    ids=["cyclic", "acyclic"],
)
def test_sparse_exact_solve_agrees_with_reference(edges: Any) -> None:
    n = 320  # above DENSE_SOLVE_LIMIT: the sparse factors are used
    sc = {
        "duration": 0.1,
        "dt": 0.02,
        "vehicles": {"count": n, "gain": 1.2},
        "graph": {"edges": edges(n), "undirected": False},
        "sensor": {"covariance": 0.0},
    }
    ours = encircle.simulate(sc)
    ref = simulate_reference(sc)
    for name in ("x", "y", "theta", "u_x", "u_y"):
        _same(ours.data[name], ref.data[name], 1e-9)
    veh = encircle.simulate(sc, schedule="vehicles")  # the same factors, solved between sweeps
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(veh.data[name], ours.data[name])


# ------------------------------------------------------------- layouts and cache
def test_record_rows_and_channels_follow_the_layout() -> None:
    from encircle.kernels import structures as ks
    from encircle.layout import STATE_CHANNELS

    rows = {name: getattr(ks, name) for name in dir(ks) if name.startswith("REC_")}
    assert sorted(rows.values()) == list(range(len(VEHICLE_VARS)))  # every variable recorded
    assert [ks.PX, ks.PY, ks.TH, ks.XCX, ks.XCY, ks.ABAR, ks.SBAR] == list(
        range(len(STATE_CHANNELS))
    )


def test_every_kernel_cache_is_stamped_with_all_kernel_sources() -> None:
    from numba.core.registry import CPUDispatcher

    from encircle.kernels import _jit, build, phases, rk4, trials, vehicles

    assert _jit.SOURCE_STAMP is not None
    seen = 0
    for module in (build, phases, rk4, trials, vehicles):
        for obj in vars(module).values():
            if isinstance(obj, CPUDispatcher):
                assert obj._cache._cache_file._source_stamp == _jit.SOURCE_STAMP, obj
                seen += 1
    assert seen > 30


_CACHED_MODULE = """
from encircle.kernels._jit import jit


@jit()
def twice(x):
    return x + x
"""

# One worker: wait until every worker is ready, then compile one signature of ``twice``
# into the shared cache. Numba's index write is delayed, so that without the cache's
# lock the workers' read-choose-write of the index would overlap for certain.
_CACHE_WORKER = """
import os, sys, time
from pathlib import Path
from numba.core import caching

folder, me, count = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
sys.path.insert(0, str(folder))
save_index = caching.IndexDataCacheFile._save_index


def slow_save_index(self, overloads):
    time.sleep(0.5)
    save_index(self, overloads)


caching.IndexDataCacheFile._save_index = slow_save_index
import cachedmod

(folder / f"ready-{me}").touch()
deadline = time.monotonic() + 120
while sum(1 for _ in folder.glob("ready-*")) < count and time.monotonic() < deadline:
    time.sleep(0.01)
cachedmod.twice(ARGS[me])
"""

_CACHE_ARGS = "ARGS = [3, 1.25, 2j, (1, 2.5)]"


def test_processes_that_fill_one_cache_at_once_keep_every_signature(tmp_path: Any) -> None:
    # Four processes compile four signatures of one cached kernel function at the same
    # moment. Every signature must then load from the cache in a new process, each with
    # its own code: the right value, and no compile.
    (tmp_path / "cachedmod.py").write_text(_CACHED_MODULE)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    worker = _CACHE_ARGS + "\n" + _CACHE_WORKER
    command = [sys.executable, "-c", worker, str(tmp_path)]
    procs = [
        subprocess.Popen([*command, str(me), "4"], env=env, stderr=subprocess.PIPE, text=True)
        for me in range(4)
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    check = f"""
import json, sys
sys.path.insert(0, {str(tmp_path)!r})
{_CACHE_ARGS}
import cachedmod
right = [cachedmod.twice(a) == a + a for a in ARGS]
print(json.dumps([right, sum(cachedmod.twice.stats.cache_misses.values())]))
"""
    out = subprocess.run(
        [sys.executable, "-c", check], env=env, capture_output=True, text=True, check=True,
        timeout=300,
    )  # fmt: skip
    right, misses = json.loads(out.stdout)
    assert right == [True] * 4
    assert misses == 0  # without the lock, three of the four signatures were lost
    from encircle.kernels._jit import LOCK_NAME

    assert any(tmp_path.joinpath("cache").rglob(LOCK_NAME))


def test_a_cache_index_naming_a_type_that_has_moved_is_compiled_again(
    tmp_path: Any, monkeypatch: Any
) -> None:
    # A cache written by an earlier version of the package pickles kernels' types that a
    # later version may have moved: the first call must compile again, not raise.
    import importlib
    import pickle

    (tmp_path / "movedmod.py").write_text(_CACHED_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("movedmod")
    assert mod.twice(2) == 4  # compiled and saved (beside the module, or in NUMBA_CACHE_DIR)
    index = Path(mod.twice._cache._cache_file._index_path)
    with open(index, "rb") as f:
        version = pickle.load(f)
    # Numba's version, then a pickle whose first opcode names a type no module has.
    index.write_bytes(pickle.dumps(version) + b"cencircle.kernels.structures\nNoSuchType\n.")
    with pytest.raises(AttributeError):
        pickle.loads(b"cencircle.kernels.structures\nNoSuchType\n.")
    monkeypatch.delitem(sys.modules, "movedmod")
    again = importlib.import_module("movedmod")
    assert again.twice(3) == 6
    assert sum(again.twice.stats.cache_misses.values()) == 1


_PARALLEL_MODULE = """
import numba as nb
from encircle.kernels._jit import jit


@jit(parallel=True, _nrt=True)
def inner(a):
    for i in nb.prange(a.size):
        a[i] = a[i] + 1.0


@jit(_nrt=True)
def outer(a):
    inner(a)
"""


def test_a_cached_caller_of_cached_parallel_code_runs_once_the_vehicle_schedule_is_imported(
    tmp_path: Any,
) -> None:
    # The vehicle schedule's shape: a kernel that calls parallel sweeps. One process
    # caches the parallel function, a second compiles the caller against that cached
    # function, a third loads only the caller. Without the threading layer started first
    # the third process crashed (a segmentation fault, checked by hand: exit -11);
    # importing the vehicle schedule starts it.
    (tmp_path / "parmod.py").write_text(_PARALLEL_MODULE)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    head = f"import sys; sys.path.insert(0, {str(tmp_path)!r}); import numpy as np; import parmod; "
    steps = [
        "a = np.ones(4); parmod.inner(a); print(a[0])",
        "a = np.ones(4); parmod.outer(a); print(a[0])",
        "import encircle.kernels.vehicles; a = np.ones(4); parmod.outer(a); print(a[0])",
    ]
    for step in steps:
        out = subprocess.run(
            [sys.executable, "-c", head + step], env=env, capture_output=True, text=True,
            timeout=300,
        )  # fmt: skip
        assert out.returncode == 0, (step, out.returncode, out.stderr[-2000:])
        assert out.stdout.strip() == "2.0"


def test_rk4_tableau_has_order_four() -> None:
    from encircle.kernels.rk4 import A_SUB, B_DEN, B_NUM, C_HALF, STAGES

    a = np.zeros((STAGES, STAGES))
    for s, coef in enumerate(A_SUB):
        a[s + 1, s] = coef
    b = np.array(B_NUM) / B_DEN
    c = np.array(C_HALF) / 2.0
    np.testing.assert_allclose(a.sum(axis=1), c)
    for got, want in [
        (b.sum(), 1.0),
        (b @ c, 1 / 2),
        (b @ c**2, 1 / 3),
        (b @ (a @ c), 1 / 6),
        (b @ c**3, 1 / 4),
        (b @ (c * (a @ c)), 1 / 8),
        (b @ (a @ c**2), 1 / 12),
        (b @ (a @ (a @ c)), 1 / 24),
    ]:
        assert got == pytest.approx(want, rel=1e-15)


# -------------------------------------------------------------- properties
def _ideal(**extra: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "duration": 4.0,
        "dt": 0.01,
        "vehicles": {"count": 5, "gain": 1.5},
        "sensor": {"covariance": 0.0},
        "target": {"motion": "line", "speed": 0.1, "heading": 0.5},
    }
    base.update(extra)
    return base


def test_error_decays_exactly_at_rate_k() -> None:
    """Equal gains, ideal sensor, fixed R: e = r_vv - R - r_vobj obeys e' = -k e."""
    r = encircle.simulate(_ideal(dt=0.0025))
    ex = r["x_vv"][0] - r["R_x"][0] - r["x_vobj"][:, None]
    ey = r["y_vv"][0] - r["R_y"][0] - r["y_vobj"][:, None]
    decay = np.exp(-1.5 * r.time)[:, None]
    np.testing.assert_allclose(ex, ex[0] * decay, rtol=0, atol=1e-6 * np.abs(ex[0]).max())
    np.testing.assert_allclose(ey, ey[0] * decay, rtol=0, atol=1e-6 * np.abs(ey[0]).max())


def test_closed_form_input() -> None:
    """u_i = r_vobj' + R_i' - k (r_vv,i - R_i - r_vobj) when every vehicle shares the target."""
    r = encircle.simulate(_ideal(duration=1.0))
    v = 0.1 * np.array([math.cos(0.5), math.sin(0.5)])
    ux = v[0] - 1.5 * (r["x_vv"][0] - r["R_x"][0] - r["x_vobj"][:, None])
    uy = v[1] - 1.5 * (r["y_vv"][0] - r["R_y"][0] - r["y_vobj"][:, None])
    np.testing.assert_allclose(r["u_x"][0], ux, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["u_y"][0], uy, rtol=0, atol=1e-12)


@st.composite
def rooted_digraphs(draw: st.DrawFn) -> tuple[int, list[list[Any]]]:
    """A random digraph rooted at the target: vehicles in a random order, each hearing the
    target or one before it, then random extra links (cycles among them)."""
    n = draw(st.integers(2, 9))
    order = draw(st.permutations(list(range(1, n + 1))))
    edges: set[tuple[Any, int]] = {("target", order[0])}
    for k in range(1, n):
        src = draw(st.sampled_from(["target", *order[:k]]))
        edges.add((src, order[k]))
    for src, dst in draw(st.lists(st.tuples(st.integers(1, n), st.integers(1, n)), max_size=2 * n)):
        if src != dst:
            edges.add((src, dst))
    return n, [list(e) for e in sorted(edges, key=str)]


@settings(max_examples=30, deadline=None)
@given(graph=rooted_digraphs(), data=st.data())
def test_the_dense_solve_in_closed_form_is_the_solve_of_m_u_equal_q(
    graph: tuple[int, list[list[Any]]], data: st.DataObject
) -> None:
    """dense_solve's U = R' - (M^-1 K M) r_hat + (M^-1 B) c equals np.linalg.solve(M, q) with
    q of (14)-(15) written out, for common and per-vehicle gains; on a fixed circle with a
    common gain, fixed_circle_inputs gives the four phases' numbers bit for bit."""
    from encircle.kernels import build
    from encircle.kernels import phases as ph
    from encircle.kernels.structures import (
        HEAD_PLAIN,
        MX,
        MY,
        NL,
        NW,
        PX,
        PY,
        RDX,
        RDY,
        RHX,
        RHY,
        ROX,
        ROY,
        TCS,
        TH,
        TSN,
        TTH,
        UX,
        UY,
        VOX,
        VOY,
        XCX,
        XCY,
    )  # fmt: skip
    from encircle.layout import CHANNELS
    from encircle.plan import make_plan

    n, edges = graph
    common = data.draw(st.booleans())
    gains = 1.5 if common else [data.draw(st.floats(0.3, 3.0)) for _ in range(n)]
    sc = encircle.load_scenario(
        {"vehicles": {"count": n, "gain": gains}, "graph": {"edges": edges, "undirected": False}}
    )
    plan = make_plan(sc)
    md = build.model(plan, True)
    assert md.solver.dense == 1
    assert md.solver.common == int(len(set(np.atleast_1d(gains))) == 1)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    law = md.law
    m = law.lead.size
    w = np.zeros((NW, n))
    lw = np.zeros((NL, m))
    w[RHX], w[RHY], w[RDX], w[RDY] = rng.normal(0.0, 2.0, (4, n))
    # The leaders' estimates as a command forms them, from random measurements, filter
    # states and target row.
    state = np.zeros((n, CHANNELS))
    state[:, PX], state[:, PY], state[:, XCX], state[:, XCY] = rng.normal(0.0, 3.0, (4, n))
    state[:, TH] = rng.uniform(-10.0, 10.0, n)
    lw[MX], lw[MY] = rng.normal(0.0, 2.0, (2, m))
    trow = rng.normal(0.0, 1.0, 10)
    ph.leader_estimates(0, m, state, lw, law, md.filter, md.F, md.G, trow, True)
    adaptive = data.draw(st.booleans())
    fm = md.formation._replace(adaptive=int(adaptive))
    ph.dense_solve(0, n, w, lw, law, fm, md.solver)

    mat = plan.scenario.network.grounded_laplacian.toarray()
    adj = plan.law.adjacency.toarray()
    k = np.asarray(law.gains)
    rhat = np.stack([w[RHX], w[RHY]], axis=1)
    rates = np.stack([w[RDX], w[RDY]], axis=1) if adaptive else np.zeros((n, 2))
    q = -k[:, None] * (law.vdeg[:, None] * rhat - adj @ rhat) + mat @ rates
    for p, i in enumerate(law.lead):
        obj = np.array([lw[ROX, p], lw[ROY, p]])
        vel = np.array([lw[VOX, p], lw[VOY, p]])
        q[i] += law.b[i] * (vel - k[i] * (rhat[i] - obj))
    want = np.linalg.solve(mat, q)
    scale = 1.0 + np.abs(want).max()
    np.testing.assert_allclose(w[UX], want[:, 0], rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(w[UY], want[:, 1], rtol=0, atol=1e-10 * scale)

    if common:
        fixed = md.formation
        one = np.zeros((NW, n))
        ph.fixed_circle_inputs(0, n, state, one, lw, law, fixed, md.solver, HEAD_PLAIN)
        three = np.zeros((NW, n))
        ph.virtual_points(0, n, state, three, law, HEAD_PLAIN)
        ph.enclosing_positions(
            0, n, state, three, law, md.adj, fixed, trow[TTH], trow[TCS], trow[TSN]
        )
        ph.dense_solve(0, n, three, lw, law, fixed, md.solver)
        ph.unicycle_inputs(0, n, three, law)
        np.testing.assert_array_equal(one, three)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-math.pi / 4, math.pi / 4))
def test_the_small_angle_polynomials_are_within_one_ulp_of_the_library(x: float) -> None:
    from encircle.kernels.trig import small_sincos

    s, c = small_sincos(x)
    assert abs(s - math.sin(x)) <= math.ulp(math.sin(x))
    assert abs(c - math.cos(x)) <= math.ulp(math.cos(x))


def test_the_small_angle_polynomials_on_a_dense_grid() -> None:
    from encircle.kernels.trig import SMALL_ANGLE, small_sincos

    xs = np.concatenate([np.linspace(-SMALL_ANGLE, SMALL_ANGLE, 20001), [0.0, 1e-300, -5e-8]])
    got = np.array([small_sincos(float(x)) for x in xs])
    assert np.all(np.abs(got[:, 0] - np.sin(xs)) <= np.spacing(np.abs(np.sin(xs))))
    assert np.all(np.abs(got[:, 1] - np.cos(xs)) <= np.spacing(np.abs(np.cos(xs))))


def _headings_with_rare_ones(seed: int, n: int) -> np.ndarray:
    """Headings over every range :func:`encircle.trig.sincos` treats apart: small, large,
    near multiples of pi/2, past the reduction's limit, and not finite."""
    from encircle.trig import REDUCE_LIMIT

    rng = np.random.default_rng(seed)
    k = rng.integers(-(2**20) + 1, 2**20, n)
    th = np.concatenate(
        [
            rng.uniform(-4.0, 4.0, n),
            rng.uniform(-REDUCE_LIMIT, REDUCE_LIMIT, n),
            k * (math.pi / 2),  # the remainder cancels here
            rng.uniform(REDUCE_LIMIT, 1e12, 8) * rng.choice([-1.0, 1.0], 8),
            [0.0, -0.0, 1e-300, np.nan, np.inf, -np.inf, REDUCE_LIMIT, -REDUCE_LIMIT],
        ]
    )
    return th[rng.permutation(th.size)]


def test_the_compiled_sincos_gives_numpys_to_the_bit() -> None:
    """:func:`.trig.sincos` (scalar, compiled) and :func:`encircle.trig.sincos` (NumPy)
    are one arithmetic: the same bits on every range, the library's where either says."""
    import numba

    from encircle.kernels.trig import fast_sincos, sincos
    from encircle.trig import library, reduce_half_pi
    from encircle.trig import sincos as np_sincos

    @numba.njit
    def both(xs, out, ok):  # type: ignore[no-untyped-def]
        for i in range(xs.size):
            out[i, 0], out[i, 1] = sincos(xs[i])
            ok[i] = fast_sincos(xs[i])[2]

    th = _headings_with_rare_ones(0, 20_000)
    out = np.empty((th.size, 2))
    ok = np.empty(th.size, dtype=np.bool_)
    both(th, out, ok)
    s, c = np_sincos(th)
    np.testing.assert_array_equal(out[:, 0], s)
    np.testing.assert_array_equal(out[:, 1], c)
    with np.errstate(invalid="ignore"):
        y0 = reduce_half_pi(th)[1]
    np.testing.assert_array_equal(ok, ~library(th, y0))
    assert (~ok).sum() > 20  # the rare cases were exercised


def test_the_sampled_phases_give_the_vehicle_models_numbers_to_the_bit() -> None:
    """The sampled tick's headings (:func:`.phases.virtual_points`, its second loop for the
    rare headings included) and arcs (:func:`.phases.arc`, likewise for the half-angles)
    are :func:`encircle.vehicles.virtual_point` and :func:`encircle.vehicles.arc_step`."""
    from encircle.kernels import build
    from encircle.kernels import phases as ph
    from encircle.kernels.structures import HEAD_PLAIN, NW, OM, VVX, VVY, C, S, V
    from encircle.layout import CHANNELS, POSE
    from encircle.plan import make_plan
    from encircle.vehicles import arc_step, virtual_point

    law = build.model(make_plan(encircle.load_scenario("paper-sim-case1")), True).law
    rng = np.random.default_rng(3)
    for rare in (False, True):
        th = _headings_with_rare_ones(1, 500) if rare else rng.uniform(-1e3, 1e3, 1500)
        n = th.size
        st_ = np.zeros((n, CHANNELS))
        st_[:, POSE] = np.column_stack([rng.uniform(-5, 5, (n, 2)), th])
        w = np.zeros((NW, n))
        ph.virtual_points(0, n, st_, w, law, HEAD_PLAIN)
        vv = virtual_point(st_[:, POSE], law.alpha, law.beta)
        np.testing.assert_array_equal(w[VVX], vv[:, 0])
        np.testing.assert_array_equal(w[VVY], vv[:, 1])
        dt = 0.1
        w[V] = rng.uniform(-2, 2, n)
        # Half-angles past the reduction's limit and near multiples of pi/2 when rare.
        w[OM] = np.where(rng.random(n) < 0.5, rng.uniform(-80, 80, n), 2 * th / dt)
        want = arc_step(st_[:, POSE].copy(), w[V].copy(), w[OM].copy(), dt)
        ph.arc(0, n, st_, w, dt)
        np.testing.assert_array_equal(st_[:, POSE], want)
        assert np.array_equal(np.isfinite(w[C]), np.isfinite(th)) and np.isfinite(w[S]).sum() > 0


# ------------------------------------------------------------ the phases' groups
def _claims(fn: Any) -> tuple[set[str], set[str]]:
    """The groups a phase's docstring says it reads and writes ("Groups: reads ...; ...")."""
    doc = " ".join((fn.py_func.__doc__ or "").split())
    found = re.search(r"Groups: reads ([a-z, ]+); writes ([a-z, ]+)\.", doc)
    assert found, f"{fn.py_func.__name__}: no 'Groups:' line"
    reads, writes = ({g.strip() for g in part.split(",")} - {"nothing"} for part in found.groups())
    return reads, writes


def _rows(groups: set[str], table: dict[str, tuple[int, int]]) -> list[int]:
    return [r for g in groups if g in table for r in range(*table[g])]


def test_each_phase_reads_and_writes_only_the_groups_its_docstring_names() -> None:
    """Each phase runs twice on work arrays equal in the groups it claims to read and
    filled with two different draws everywhere else: what it writes is the same both
    times (it read nothing else), and every row outside the groups it claims to write
    keeps its value."""
    from encircle.kernels import build
    from encircle.kernels import phases as ph
    from encircle.kernels import teams as chg
    from encircle.kernels.structures import (
        HEAD_PLAIN,
        LEADER_GROUPS,
        NL,
        NW,
        RESPACE,
        VEHICLE_GROUPS,
    )
    from encircle.layout import CHANNELS
    from encircle.plan import make_plan

    exact = build.model(make_plan(encircle.load_scenario("paper-sim-case1")), True)
    adaptive = build.model(make_plan(encircle.load_scenario("paper-sim-case2")), False)
    # The mean heading rule reads the neighbours' cos and sin; the estimated mode the
    # leaders' Kalman estimates; later stages the held measurement term.
    fm = adaptive.formation._replace(heading_sum=0, heading_ref=0, speed_ref=0)
    filt = exact.filter._replace(est=1)
    law, adj = exact.law, exact.adj
    n, m = law.gains.size, law.lead.size
    rng = np.random.default_rng(11)
    st_ = rng.uniform(-2.0, 2.0, (n, CHANNELS))
    trow = rng.uniform(-1.0, 1.0, 10)
    rrow = rng.uniform(-1.0, 1.0, (n, RESPACE))
    calls = {
        ph.virtual_points: lambda w, lw: ph.virtual_points(0, n, st_, w, law, HEAD_PLAIN),
        ph.enclosing_positions: lambda w, lw: ph.enclosing_positions(
            0, n, st_, w, law, adj, fm, 0.3, math.cos(0.3), math.sin(0.3)
        ),
        ph.leader_estimates: lambda w, lw: ph.leader_estimates(
            0, m, st_, lw, law, filt, exact.F, exact.G, trow, False
        ),
        ph.law_rhs: lambda w, lw: ph.law_rhs(0, n, w, lw, law, adj, fm),
        ph.sampled_solve: lambda w, lw: ph.sampled_solve(0, n, w, law, adj),
        ph.dense_solve: lambda w, lw: ph.dense_solve(0, n, w, lw, law, fm, exact.solver),
        ph.unicycle_inputs: lambda w, lw: ph.unicycle_inputs(0, n, w, law),
        ph.speed_statistic: lambda w, lw: ph.speed_statistic(0, n, st_, w, lw, law, adj, fm),
        ph.objective_errors: lambda w, lw: ph.objective_errors(0, n, st_, w, fm, trow[:5], True),
        chg.team_positions: lambda w, lw: chg.team_positions(0, n, w, rrow),
    }
    for fn, call in calls.items():
        reads, writes = _claims(fn)
        same = (rng.uniform(-1.0, 1.0, (NW, n)), rng.uniform(-1.0, 1.0, (NL, m)))
        runs = []
        for _ in range(2):
            w = rng.uniform(-1.0, 1.0, (NW, n))
            lw = rng.uniform(-1.0, 1.0, (NL, m))
            w[_rows(reads, VEHICLE_GROUPS)] = same[0][_rows(reads, VEHICLE_GROUPS)]
            lw[_rows(reads, LEADER_GROUPS)] = same[1][_rows(reads, LEADER_GROUPS)]
            before = (w.copy(), lw.copy())
            call(w, lw)
            runs.append((before, (w, lw)))
        name = fn.py_func.__name__
        wrote = 0
        for a, table in enumerate((VEHICLE_GROUPS, LEADER_GROUPS)):
            mine = _rows(writes, table)
            others = [r for r in range(runs[0][0][a].shape[0]) if r not in mine]
            for before, after in runs:
                np.testing.assert_array_equal(after[a][others], before[a][others], err_msg=name)
            (b0, a0), (b1, a1) = ((r[0][a][mine], r[1][a][mine]) for r in runs)
            written = (a0 != b0) | (a1 != b1)
            np.testing.assert_array_equal(a0[written], a1[written], err_msg=name)
            wrote += int(written.sum())
        assert wrote > 0 or not writes, name


@settings(max_examples=50, deadline=None)
@given(
    theta=st.floats(-1e4, 1e4),
    delta=st.floats(-1.0, 1.0),
)
def test_a_later_stage_turns_the_steps_heading(theta: float, delta: float) -> None:
    """HEAD_TURN and HEAD_FIRST: cos and sin of theta + delta from the kept ones by the
    small turn delta (sincos past pi/4), within a few ulp of the library's at the rounded
    heading; the anchor is :func:`encircle.trig.sincos`'s pair."""
    from encircle.kernels import phases as ph
    from encircle.kernels.structures import (
        C0,
        DSTEP,
        DTH,
        HEAD_ANCHOR,
        HEAD_FIRST,
        HEAD_TURN,
        NW,
        S0,
        TH,
    )  # fmt: skip
    from encircle.layout import CHANNELS
    from encircle.trig import sincos

    st_ = np.zeros((1, CHANNELS))
    w = np.zeros((NW, 1))
    st_[0, TH] = theta
    first = ph.heading(0, st_, w, HEAD_ANCHOR)
    s0, c0 = sincos(theta)
    assert first == (c0, s0)
    assert (w[C0, 0], w[S0, 0]) == first
    # The stage heading theta + delta is itself rounded, and the anchor is within an ulp
    # (at most 1.1e-16) of the library's.
    tol = 5.2e-16 + math.ulp(theta)
    for turn, row in ((HEAD_TURN, DTH), (HEAD_FIRST, DSTEP)):
        w[C0, 0], w[S0, 0] = first
        w[row, 0] = delta
        st_[0, TH] = theta + delta
        c, s = ph.heading(0, st_, w, turn)
        assert abs(c - math.cos(theta + delta)) <= tol
        assert abs(s - math.sin(theta + delta)) <= tol
        assert abs(c * c + s * s - 1.0) <= 1e-15
        # A step's first stage keeps its own for the later stages; a later stage does not.
        kept = (c, s) if turn == HEAD_FIRST else first
        assert (w[C0, 0], w[S0, 0]) == kept


@pytest.mark.parametrize("turn", ["HEAD_PLAIN", "HEAD_ANCHOR", "HEAD_FIRST", "HEAD_TURN"])
def test_the_headings_pass_gives_every_vehicles_heading_to_the_bit(turn: str) -> None:
    """phases.headings (a call-free first pass, then the rare vehicles again) writes each
    vehicle's phases.heading, kept pair included, bit for bit, over small, large,
    cancelling and non-finite turns and headings, and touches no vehicle outside lo..hi."""
    from encircle.kernels import phases as ph
    from encircle.kernels import structures as ks
    from encircle.kernels.structures import C0, DSTEP, DTH, NW, S0, TH, C, S
    from encircle.layout import CHANNELS

    mode = getattr(ks, turn)
    rng = np.random.default_rng(7)
    theta = _headings_with_rare_ones(11, 300)
    n = theta.size
    st_ = np.zeros((n, CHANNELS))
    st_[:, TH] = theta
    w = np.zeros((NW, n))
    w[C0], w[S0] = rng.normal(0.0, 1.0, (2, n))
    turns = rng.uniform(-0.5, 0.5, n)
    odd = rng.random(n) < 0.1  # turns past pi/4, and not finite
    turns[odd] = rng.choice([0.79, -3.0, 40.0, np.inf, -np.inf, np.nan], odd.sum())
    w[DTH] = turns
    w[DSTEP] = rng.permutation(turns)
    lo, hi = 3, n - 5
    got = w.copy()
    ph.headings(lo, hi, st_, got, mode)
    want = w.copy()
    for i in range(lo, hi):
        want[C, i], want[S, i] = ph.heading(i, st_, want, mode)
    np.testing.assert_array_equal(got, want)
    assert mode in (ks.HEAD_PLAIN, ks.HEAD_TURN) or not np.array_equal(got[C0], w[C0])


def test_the_stage_and_the_combination_are_the_tableaus_sums_elementwise() -> None:
    """rk4.stage's Y + h k and rk4.combine's y + dt/6 (k1 + 2 k2 + 2 k3 + k4) (a flat loop)
    are NumPy's same sums bit for bit on vehicles lo..hi (and the kept channel's, the
    heading's, increments into w[DTH], w[DSTEP]); the other vehicles are not touched."""
    from encircle.kernels import build, rk4
    from encircle.kernels import phases as ph
    from encircle.kernels.structures import DSTEP, DTH, NL, NW, OM, TH
    from encircle.layout import CHANNELS
    from encircle.plan import make_plan

    rng = np.random.default_rng(3)
    n, lo, hi = 11, 2, 9
    md = build.model(make_plan(encircle.load_scenario({"vehicles": {"count": n}})), True)
    w = rng.normal(0.0, 1.0, (NW, n))
    lw = rng.normal(0.0, 1.0, (NL, md.law.lead.size))
    y = rng.normal(0.0, 5.0, (n, CHANNELS))
    kout = np.zeros((n, CHANNELS))
    ynext = np.full((n, CHANNELS), 7.0)
    h = 0.005
    w0 = w.copy()
    ph.derivative(lo, hi, w, lw, md.law, md.formation, md.filter.on, kout)
    rk4.stage(lo, hi, kout, y, ynext, h, TH, w[DTH])
    part = slice(lo, hi)
    np.testing.assert_array_equal(ynext[part], y[part] + h * kout[part])
    assert (ynext[:lo] == 7.0).all() and (ynext[hi:] == 7.0).all()
    np.testing.assert_array_equal(kout[part, TH], w0[OM, part])
    np.testing.assert_array_equal(w[DTH, part], h * kout[part, TH])
    np.testing.assert_array_equal(np.delete(w, DTH, axis=0), np.delete(w0, DTH, axis=0))

    slopes = rng.normal(0.0, 1.0, (rk4.STAGES + 1, n, CHANNELS))
    before = y.copy()
    dt = 0.01
    rk4.combine(lo, hi, y, slopes, dt, TH, w[DSTEP])
    k1, k2, k3, k4 = slopes[:4, part]
    acc = rk4.B_NUM[0] * k1 + rk4.B_NUM[1] * k2
    inc = (dt / rk4.B_DEN) * (acc + rk4.B_NUM[2] * k3 + rk4.B_NUM[3] * k4)
    np.testing.assert_array_equal(y[part], before[part] + inc)
    np.testing.assert_array_equal(w[DSTEP, part], inc[:, TH])
    np.testing.assert_array_equal(np.delete(y, part, axis=0), np.delete(before, part, axis=0))


def test_the_turned_headings_stay_those_of_the_recorded_headings() -> None:
    """Over Case 1's 5,000 steps (a sincos every ANCHOR_STEPS steps, turns in between),
    the virtual points r + Rot(theta) r_d agree with the recorded headings to 1e-13 m."""
    r = encircle.simulate("paper-sim-case1")
    alpha, beta = r.scenario.vehicles.offset
    th = r["theta"][0]
    x_vv = r["x"][0] + alpha * np.cos(th) - beta * np.sin(th)
    y_vv = r["y"][0] + alpha * np.sin(th) + beta * np.cos(th)
    assert np.abs(x_vv - r["x_vv"][0]).max() <= 1e-13
    assert np.abs(y_vv - r["y_vv"][0]).max() <= 1e-13


def test_sampled_mode_stability() -> None:
    """Ring of 6, leaders {1, 2}, k = 1.5: unstable from T_s ~ 0.066 s (NOTES section 3)."""
    base = {"mode": "sampled", "dt": 0.01, "duration": 20.0, "sensor": {"covariance": 0.0}}
    with pytest.raises(encircle.UnstableSettingError) as info:
        encircle.simulate({**base, "sample_period": 0.08})
    assert info.value.max_stable_period == pytest.approx(0.066, abs=0.002)
    r = encircle.simulate({**base, "sample_period": 0.05}, record="metrics")
    assert r.metrics["final_max_abs_err_radius"] < 1e-3
    bad = encircle.simulate({**base, "sample_period": 0.08, "allow_unstable": True}, record=10)
    assert np.abs(bad["err_radius"][0, -1]).max() > 0.1


# ------------------------------------------- threads, schedules and grouping
def test_threads_and_schedules_do_not_change_numbers() -> None:
    sc = "paper-sim-case2"
    kw: dict[str, Any] = {"trials": 3, "seed": 5}
    sc_short = encircle.load_scenario(sc).replace(duration=2.0)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = encircle.simulate(sc_short, **kw)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = encircle.simulate(sc_short, **kw)
    finally:
        numba.set_num_threads(before)
    veh = encircle.simulate(sc_short, schedule="vehicles", **kw)
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(one.data[name], two.data[name])
        np.testing.assert_array_equal(one.data[name], veh.data[name])


#: Run in a fresh process with an empty Numba cache: the presets of both modes, then the
#: number of compiled signatures of the kernels of each feature and mode.
_COMPILED = """
import json, sys, warnings
import encircle
from encircle.kernels import barrier, iterative, phases, teams, trials, vehicles
warnings.simplefilter("ignore")
kernels = {
    "steps_exact": trials.steps_exact, "steps_sampled": trials.steps_sampled,
    "vehicles_exact": vehicles.vehicles_exact, "vehicles_sampled": vehicles.vehicles_sampled,
    "safety filter": barrier._filter_all, "its usual case": barrier.filter_inputs,
    "escape": barrier.escape_step, "body metrics": barrier.separations,
    "team links": teams.team_links, "team solve": teams.team_exact_solve,
    "iterative solve": iterative.iterative_solve, "sparse solve": phases.sparse_solve,
    "dense solve": phases.dense_solve, "fixed circle": phases.fixed_circle_inputs,
    "sampled solve": phases.sampled_solve,
    "Kalman update": phases.track_samples, "record": phases.record,
    "metrics": phases.accumulate,
}
for name in sys.argv[1:]:
    sc = encircle.load_scenario(name)
    encircle.simulate(sc.replace(duration=max(4 * sc.dt, sc.sensor.period)))
    print(json.dumps({k: len(f.signatures) for k, f in kernels.items()}))
"""


def test_a_run_compiles_only_the_kernels_of_what_it_uses(tmp_path: Any) -> None:
    # Case 1 (exact, a fixed circle on the dense solve, a full record, no safety filter,
    # no estimates) compiles its one kernel and the phases it calls, and nothing of the
    # features it does not use; the experiment (sampled) then adds the sampled kernel
    # and the sampled solve only. Would a flag fail to prune its branch, the kernels
    # under it would be compiled with the step (Numba types every call it keeps).
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", _COMPILED, "paper-sim-case1", "paper-experiment"],
        capture_output=True, text=True, env=env, check=True, timeout=900,
    )  # fmt: skip
    exact, both = (json.loads(line) for line in out.stdout.splitlines()[-2:])
    used = {"steps_exact", "fixed circle", "record"}
    assert {k for k, v in exact.items() if v} == used
    assert {k for k, v in both.items() if v} == used | {"steps_sampled", "sampled solve"}
    assert exact["steps_exact"] == 1 and both["steps_sampled"] == 1


def test_sampled_vehicle_schedule_matches_trial_schedule() -> None:
    sc = encircle.load_scenario("paper-experiment").replace(duration=4.0)
    a = encircle.simulate(sc, trials=2, record="metrics")
    b = encircle.simulate(sc, trials=2, record="metrics", schedule="vehicles")
    for name, values in a.trial_metrics.items():
        np.testing.assert_array_equal(values, b.trial_metrics[name])


def test_the_vehicle_schedule_in_segments_gives_the_trial_schedules_numbers() -> None:
    # The experiment (a fixed circle, nine steps between ticks) on the vehicle schedule,
    # run in segments (progress reports), whose sampled law sums packed neighbour values:
    # not a number may differ from the trial schedule's.
    sc = encircle.load_scenario("paper-experiment").replace(duration=4.0)
    seen: list[float] = []
    a = encircle.simulate(sc, trials=2, record="metrics")
    b = encircle.simulate(sc, trials=2, record="metrics", schedule="vehicles", progress=seen.append)
    assert len(seen) > 10
    for name, values in a.trial_metrics.items():
        np.testing.assert_array_equal(values, b.trial_metrics[name])


def test_fused_sampled_ticks_match_the_trial_schedule() -> None:
    # The vehicle schedule fuses the independent sweeps of a sampled tick; with the
    # speed-adaptive formation (its extra sweeps), steps between ticks (sample period
    # 4 dt) and active saturation, every recorded value must still be the same.
    sc = encircle.apply_overrides(
        "paper-sim-case2",
        [
            'mode="sampled"',
            "dt=0.01",
            "sample_period=0.04",
            "duration=3.0",
            "allow_unstable=true",
            "vehicles.v_max=0.3",
            "vehicles.omega_max=1.0",
        ],
    )
    a = encircle.simulate(sc, trials=2, seed=4)
    b = encircle.simulate(sc, trials=2, seed=4, schedule="vehicles")
    assert np.nanmax(np.abs(a.data["v"])) == pytest.approx(0.3)  # saturation is active
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(a.data[name], b.data[name])
    for name, values in a.trial_metrics.items():
        np.testing.assert_array_equal(values, b.trial_metrics[name])


@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_schedules_agree_over_several_vehicle_blocks(mode: str) -> None:
    from encircle.kernels.structures import BLOCK

    n = 2 * BLOCK + 100  # three blocks, the last one short
    sc = {
        "duration": 0.06,
        "dt": 0.02,
        "mode": mode,
        "sample_period": 0.04,
        "allow_unstable": True,
        "vehicles": {"count": n, "gain": 0.8},
        "graph": {"edges": _ring(n, [1, BLOCK + 7]), "undirected": True},
        "formation": {"kind": "speed-adaptive"},
    }
    a = encircle.simulate(sc, trials=2, schedule="trials")
    b = encircle.simulate(sc, trials=2, schedule="vehicles")
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(a.data[name], b.data[name])


def test_trial_of_a_large_run_equals_the_trial_alone() -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(duration=0.2, dt=0.02)
    many = encircle.simulate(sc, trials=1000, seed=3)
    for i in (0, 737, 999):
        alone = encircle.simulate(sc, trials=1, seed=3, first_trial=i)
        for name in VEHICLE_VARS:
            np.testing.assert_array_equal(many.data[name][i], alone.data[name][0])


# ---------------------------------------------------------- recording modes
CASE = encircle.load_scenario("paper-sim-case1").replace(duration=3.0, dt=0.02)


def test_every_kth_step() -> None:
    full = encircle.simulate(CASE, trials=2)
    every = encircle.simulate(CASE, trials=2, record=7)
    np.testing.assert_array_equal(every.time, full.time[::7])
    for name in every.data:
        src = full.data[name][:, ::7] if full.data[name].ndim == 3 else full.data[name][::7]
        np.testing.assert_array_equal(every.data[name], src)
    for name, values in full.trial_metrics.items():
        np.testing.assert_allclose(every.trial_metrics[name], values, rtol=1e-12, atol=1e-15)


def test_metrics_equal_those_of_a_full_run() -> None:
    full = encircle.simulate(CASE, trials=5, seed=11)
    only = encircle.simulate(CASE, trials=5, seed=11, record="metrics")
    assert not any(name in only.data for name in VEHICLE_VARS)
    assert only.trials == 5
    e = full.errors
    expect = summary_metrics(
        full.time, e["err_radius"], e["err_spacing"], e["err_heading"], CASE.formation.radius
    )
    for name, values in expect.items():
        np.testing.assert_allclose(only.trial_metrics[name], values, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(
        only.trial_metrics["filter_rmse"], full.trial_metrics["filter_rmse"], rtol=1e-12
    )
    # The same metrics undefined (None) in both, the others equal.
    undefined = {name for name, value in full.metrics.items() if value is None}
    assert undefined == {name for name, value in only.metrics.items() if value is None}
    defined = {name: value for name, value in full.metrics.items() if value is not None}
    assert {name: only.metrics[name] for name in defined} == pytest.approx(defined, rel=1e-12)
    idx = np.searchsorted(full.time, only.time)
    np.testing.assert_allclose(full.time[idx], only.time)
    for name, q in only.error_quantiles.items():
        assert q.shape == (len(QUANTILES), only.time.size)
        np.testing.assert_allclose(q, full.error_quantiles[name][:, idx], rtol=1e-12, atol=1e-15)
    ds = only.to_xarray()
    assert ds["final_max_abs_err_radius"].dims == ("trial",)
    assert ds["quantile_err_radius"].dims == ("quantile", "time")
    with pytest.raises(KeyError, match="record='full'"):
        only["x"]


def test_metrics_memory_follows_what_is_kept() -> None:
    r = encircle.simulate(CASE, trials=3, record="metrics")
    kept = sum(a.nbytes for a in r.data.values())
    kept += sum(a.nbytes for a in (r.quantiles or {}).values())
    assert kept < 20_000  # no (trials, steps, N) array survives


def test_bad_record_option() -> None:
    with pytest.raises(encircle.ScenarioError, match="record"):
        encircle.simulate(CASE, record="everything")  # type: ignore[arg-type]
    with pytest.raises(encircle.ScenarioError, match="record"):
        encircle.simulate(CASE, record=0)


def test_progress_is_reported_and_changes_nothing() -> None:
    seen: list[float] = []
    a = encircle.simulate(CASE, trials=2, progress=seen.append)
    b = encircle.simulate(CASE, trials=2)
    assert 1 < len(seen) <= 101
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(a.data[name], b.data[name])


# ------------------------------------------------------------------ failures


@pytest.mark.parametrize("schedule", ["trials", "vehicles"])
@pytest.mark.parametrize("record", ["full", "metrics"])
def test_numerical_failure_keeps_the_partial_result(record: Any, schedule: Any) -> None:
    sc = encircle.load_scenario("paper-sim-case1").replace(
        **{"duration": 2.0, "dt": 0.02, "filter.enabled": False, "sensor.covariance": 0.0}
    )

    def fn(t: float) -> tuple[Any, ...]:
        x = 0.06 * t if t < 1.0 else float("nan")
        return ((x, 0.0), (0.06, 0.0), 0.0, 0.0)

    with pytest.raises(encircle.NumericalError) as info:
        encircle.simulate(
            sc,
            trials=2,
            first_trial=4,
            target=CallableTarget(fn),
            record=record,
            schedule=schedule,
        )
    err = info.value
    assert err.time == pytest.approx(1.0)
    assert (err.vehicle, err.trial) == (1, 4)
    assert not err.result.complete
    assert err.result.time[-1] < 1.0
    if record == "full":
        assert err.result.time.size == 50
        assert np.isfinite(err.result["x"]).all()


# ------------------------------------------------------------ the safety phases
#: A start region with room for 70 vehicles' safe starts.
WIDE = {"vehicles.initial_region": {"x": [-10.0, 0.0], "y": [-6.0, 6.0]}}


def _case1(**updates: Any) -> encircle.Scenario:
    return encircle.load_scenario("paper-sim-case1").replace(**updates)


def _in_formation(sc: encircle.Scenario) -> list[list[float]]:
    """Poses on the enclosing circle (16) about the virtual target at t = 0, heading 0."""
    alpha, beta = sc.vehicles.offset
    a = sc.angles
    xi = sc.formation.radius
    return [[alpha + xi * math.cos(t) - alpha, beta + xi * math.sin(t) - beta, 0.0] for t in a]


@pytest.mark.parametrize("on", [False, True])
@pytest.mark.parametrize("count", [6, 70])  # a pair loop, a cell list
def test_body_metrics_on_the_fly_equal_their_numpy_definition(on: bool, count: int) -> None:
    sc = _case1(
        **{"duration": 4.0, "safety.enabled": on, "vehicles.count": count, "formation.radius": 10.0,
           "graph.edges": _ring(count, [1, 2]), "graph.undirected": True,
           **(WIDE if count > 6 else {})}
    )  # fmt: skip
    fly = encircle.simulate(sc, trials=3, seed=5, record=1)
    assert fly.summary is not None
    ref = fly.trial_metrics  # on the fly, every step
    numpy = dataclasses.replace(fly, summary=None).trial_metrics  # from the records
    for name in ("min_separation", "min_target_distance", "collisions"):
        np.testing.assert_allclose(ref[name], numpy[name], rtol=1e-15, err_msg=name)
    if not on and count == 6:
        assert numpy["collisions"].sum() > 0  # the case the metric must see


def test_body_metrics_can_be_left_out_of_a_point_mass_run() -> None:
    sc = _case1(duration=4.0)
    both = encircle.simulate(sc, trials=3, seed=5, record="metrics").trial_metrics
    off = encircle.simulate(
        sc.replace(**{"safety.body_metrics": False}), trials=3, seed=5, record="metrics"
    ).trial_metrics
    for name in ("min_separation", "min_target_distance", "collisions"):
        assert np.isnan(off[name]).all(), name
        assert np.isfinite(both[name]).all(), name
    for name in ("final_max_abs_err_radius", "final_max_abs_err_spacing", "filter_rmse"):
        np.testing.assert_array_equal(off[name], both[name], err_msg=name)
    with pytest.raises(encircle.ScenarioError, match=r"safety\.body_metrics"):
        sc.replace(**{"safety.enabled": True, "safety.body_metrics": False})


def test_a_packed_team_counts_its_overlaps_from_below_and_stays_cheap() -> None:
    # 300 vehicles in a 1 m square: thousands of overlapping pairs at the start, more
    # than half the pair set holds, so the count stops probing and becomes an upper bound.
    n = 300
    sc = _case1(
        **{"duration": 0.5, "vehicles.count": n, "formation.radius": 10.0,
           "graph.edges": _ring(n, [1, 2]), "graph.undirected": True,
           "vehicles.initial_region": {"x": [-0.5, 0.5], "y": [-0.5, 0.5]}}
    )  # fmt: skip
    res = encircle.simulate(sc, trials=1, seed=2, record=1)
    fly = res.trial_metrics["collisions"][0]
    exact = dataclasses.replace(res, summary=None).trial_metrics["collisions"][0]
    assert exact > 1024  # more pairs than half the set's 2,048 slots
    assert fly >= exact


@st.composite
def safe_scenarios(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(3, 7))
    mode = draw(st.sampled_from(["exact", "sampled"]))
    sc: dict[str, Any] = {
        "duration": 8.0,
        "dt": 0.02,
        "mode": mode,
        "sample_period": 0.1,
        "allow_unstable": True,
        "seed": draw(st.integers(0, 1000)),
        "vehicles": {
            "count": n,
            "gain": draw(st.floats(0.5, 2.0)),
            "offset": [draw(st.floats(0.1, 0.3)), 0.0],
            "initial_region": {"x": [-3.0, 0.0], "y": [-2.0, 2.0]},
        },
        "formation": {"radius": 3.0},
        "graph": {"edges": _ring(n, [1, 2]), "undirected": True},
        "safety": {"enabled": True, "robot_radius": draw(st.floats(0.05, 0.15))},
    }
    if mode == "sampled":
        # Speed limits bound the arcs between ticks: the guarantee at every dt point.
        sc["vehicles"] |= {"v_max": 1.0, "omega_max": 4.0}
    return sc


@settings(max_examples=6, deadline=None)
@given(safe_scenarios())
def test_the_filter_keeps_the_bodies_apart_at_every_step(sc: dict[str, Any]) -> None:
    res = encircle.simulate(sc, trials=4, record="metrics")
    m = res.trial_metrics
    rho = sc["safety"]["robot_radius"]
    assert np.all(m["min_separation"] >= 2 * rho - 2e-3), m["min_separation"]
    assert np.all(m["collisions"] == 0)


def test_the_filter_is_the_identity_while_no_constraint_is_active() -> None:
    base = _case1(duration=10.0)
    data = base.to_dict()
    del data["vehicles"]["initial_region"]
    data["vehicles"]["initial_poses"] = _in_formation(base)
    off = encircle.simulate(data)
    on = encircle.simulate(encircle.load_scenario(data).replace(**{"safety.enabled": True}))
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(on[name], off[name], err_msg=name)
    assert on.metrics["safety_infeasible"] == 0


@pytest.mark.parametrize("grid", [0, 1])
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 12))
def test_the_compiled_filter_equals_the_reference_team_filter(grid: int, seed: int, n: int) -> None:
    from encircle import safety
    from encircle.kernels import barrier, build
    from encircle.kernels.structures import NW, TH, TRX, TRY, TVX, TVY, UX, UY, VVX, VVY
    from encircle.layout import CHANNELS
    from encircle.plan import make_plan

    rng = np.random.default_rng(seed)
    sc = _case1(
        **{"safety.enabled": True, "vehicles.v_max": 0.5, "vehicles.omega_max": 2.0,
           "obstacles": [{"center": [9.0, 9.0], "radius": 0.5}], "vehicles.count": n,
           "graph.edges": _ring(n, [1]), "graph.undirected": True, "formation.radius": 5.0}
    )  # fmt: skip
    plan = make_plan(sc)
    md = build.model(plan, True)
    sf = md.safety._replace(grid=grid)
    scr = build.scratch(plan, md._replace(safety=sf), 1)
    pts = rng.uniform(-1.5, 1.5, (n, 2))
    nom = rng.normal(0.0, 0.5, (n, 2))
    heads = rng.uniform(-math.pi, math.pi, n)
    w = np.zeros((NW, n))
    w[VVX], w[VVY], w[UX], w[UY] = pts[:, 0], pts[:, 1], nom[:, 0], nom[:, 1]
    state = np.zeros((n, CHANNELS))
    state[:, TH] = heads
    trow = np.zeros(10)
    trow[[TRX, TRY, TVX, TVY]] = [0.3, -0.2, 0.06, 0.0]
    cx, cy, start, fill, order = (x[0] for x in (scr.cx, scr.cy, scr.start, scr.fill, scr.order))
    if grid:
        barrier.bin_points(w[VVX], w[VVY], sf.cell, cx, cy, start, fill, order)
    barrier.filter_inputs(
        0,
        n,
        state,
        w,
        md.law.alpha,
        md.law.beta,
        sf,
        scr.a[0],
        scr.b[0],
        cx,
        cy,
        start,
        order,
        trow,
    )
    ref, _ = safety.filter_inputs(
        pts, nom, distance=sf.d_pair, sensing_radius=math.sqrt(sf.sensing2), gamma=sf.gamma,
        target=trow[[TRX, TRY]], target_velocity=trow[[TVX, TVY]], target_distance=sf.d_target,
        obstacles=sf.obs, margin=0.0, headings=heads, offset=tuple(sc.vehicles.offset),
        v_max=0.5, omega_max=2.0,
    )  # fmt: skip
    np.testing.assert_array_equal(w[UX], ref[:, 0])
    np.testing.assert_array_equal(w[UY], ref[:, 1])


def test_two_groups_crossing_head_on_do_not_collide() -> None:
    data = _case1(duration=30.0).to_dict()
    del data["vehicles"]["initial_region"]
    left = [[-4.0, y, 0.0] for y in (-0.8, 0.0, 0.8)]
    right = [[4.0, y, math.pi] for y in (-0.8, 0.0, 0.8)]
    data["vehicles"]["initial_poses"] = left + right
    off = encircle.simulate(data)
    on = encircle.simulate(encircle.load_scenario(data).replace(**{"safety.enabled": True}))
    assert off.metrics["collisions"] >= 1  # without the filter two bodies meet
    assert on.metrics["collisions"] == 0
    assert on.metrics["min_separation"] >= 0.2 - 2e-3
    assert on.metrics["final_max_abs_err_radius"] < 0.05  # and the team still encloses


#: A start of Case 1 (seed 11, trial 12, rounded) where vehicles 2 and 6 must swap sides
#: behind the target: without the escape rule they stall against the target's keep-out
#: disc and each other for good.
CROSSING = [[-2.01, 2.28, 2.84], [-2.33, -0.41, 1.72], [-2.77, 0.62, 4.98],
            [-3.89, -1.22, 5.45], [-3.86, 1.39, 2.53], [-1.69, 1.24, 0.39]]  # fmt: skip


@pytest.mark.parametrize("schedule", ["trials", "vehicles"])
def test_the_escape_rule_resolves_a_crossing_deadlock(schedule: str) -> None:
    data = _case1(duration=30.0, **{"sensor.covariance": 0.0}).to_dict()
    del data["vehicles"]["initial_region"]
    data["vehicles"]["initial_poses"] = CROSSING
    sc = encircle.load_scenario(data).replace(**{"safety.enabled": True})
    stuck = encircle.simulate(sc.replace(**{"safety.escape": False}), record="metrics").metrics
    assert stuck["safety_deadlocks"] == 2 and stuck["final_max_abs_err_radius"] > 1.0
    free = encircle.simulate(sc, record="metrics", schedule=schedule).metrics
    assert free["safety_deadlocks"] == 0
    assert free["final_max_abs_err_radius"] < 0.05 * 2.0  # C1 met
    assert free["collisions"] == 0 and free["min_separation"] >= 0.2 - 2e-3


@pytest.mark.slow
def test_case1_from_random_starts_with_safety_meets_c1_to_c3() -> None:
    """250 random starts of Case 1 (seed 11), the filter with its defaults: no collision,
    bodies at least 2 rho - 2 mm apart, C1 and C2 in at least 99 % of the trials; C3 (and
    so C1-C3) in at least 99 % without the measurement noise, whose heading jitter alone
    decides C3 (about a third of the trials miss it with the noise, filter on or off)."""
    from encircle.report import HEADING_TOL, RADIUS_TOL, SPACING_TOL

    trials = 250
    for noise in (0.01, 0.0):
        sc = _case1(**{"safety.enabled": True, "sensor.covariance": noise})
        m = encircle.simulate(sc, trials=trials, seed=11, record="metrics").trial_metrics
        assert np.all(m["collisions"] == 0)
        assert m["min_separation"].min() >= 2 * 0.1 - 2e-3
        ok = (m["final_max_abs_err_radius"] < RADIUS_TOL * 2.0) & (
            m["final_max_abs_err_spacing"] < SPACING_TOL * 2 * math.pi / 6
        )
        assert ok.sum() >= 0.99 * trials
        if noise == 0.0:
            ok &= m["final_max_abs_err_heading"] < HEADING_TOL
            assert ok.sum() >= 0.99 * trials


def test_a_team_of_20_on_the_smallest_feasible_circle_stays_apart() -> None:
    n = 20
    ring = {"vehicles.count": n, "graph.edges": _ring(n, [1, 2]), "graph.undirected": True}

    def feasible(radius: float) -> bool:
        try:
            _case1(**{"safety.enabled": True, **ring, "formation.radius": radius})
        except encircle.ScenarioError:
            return False
        return True

    lo, hi = 1.0, 4.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    sc = _case1(**{"safety.enabled": True, "duration": 30.0, **ring, "formation.radius": hi})
    m = encircle.simulate(sc, trials=4, seed=1, record="metrics").trial_metrics
    assert np.all(m["collisions"] == 0)
    assert np.all(m["min_separation"] >= 0.2 - 2e-3)


@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_schedules_agree_with_the_filter_on(mode: str) -> None:
    sc = encircle.load_scenario("paper-experiment").replace(
        **{"safety.enabled": True, "duration": 6.0, "mode": mode, "vehicles.count": 70,
           "graph.edges": _ring(70, list(range(1, 71))), "graph.undirected": True,
           "formation.radius": 10.0,
           **WIDE}
    )  # fmt: skip
    a = encircle.simulate(sc, trials=1, seed=2, record=1, schedule="trials")
    b = encircle.simulate(sc, trials=1, seed=2, record=1, schedule="vehicles")
    for name in VEHICLE_VARS:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert a.trial_metrics["collisions"][0] == 0
