"""Mutation testing of the modules that protect robots and data (``make mutate``).

Each module is mutated by cosmic-ray, one small change at a time, and the module's own
focused tests are run against every mutant: a mutant the tests fail on is *killed*, one
they pass is a *survivor* (a change of behaviour no test notices, or an equivalent
mutant, which changes nothing). The kill rate is killed / (killed + survived).

How it runs, and why:

* In a scratch copy of the repository (``build/mutate/<module>/``, the tracked and
  untracked-but-not-ignored files of the working tree), imported through ``PYTHONPATH``:
  cosmic-ray edits the module's file in place, and an interrupted run must never leave
  a mutant in the working tree.
* With Numba's compiler off (``NUMBA_DISABLE_JIT=1``) for the modules the kernels compile
  in (``kernels/*``, ``safety.py``): every kernel's cache is stamped with those sources
  (``kernels/_jit.py``), so each mutant would recompile the kernels its tests call
  (minutes each); as Python they run unchanged, mutated, at once. The tests chosen for
  those modules call the filter directly and never a whole simulation. mutmut, the other
  tool of the field, does not mutate decorated functions, i.e. any kernel.
* A mutation-testing set of operators (cosmic-ray's others, e.g. ``+`` into ``<<``, are
  killed by any test and only multiply the run): arithmetic and comparison operators
  into their neighbours, numbers, booleans, ``and``/``or``, ``not``, ``break`` and
  ``continue``, unary minus and loops of zero iterations.
* ``--sample N`` runs a random sample (fixed seed) of N mutants of each module, the
  others marked skipped, so that a loaded machine gets an estimate with its count;
  ``--minutes M`` stops a module after M minutes, leaving its rest pending.

The report (``build/mutate/report.md``) has the counts and the kill rate per module and
every survivor (its operator, line and the source line); ``docs/testing.md`` keeps the
last one, with why each remaining survivor is equivalent.
"""

from __future__ import annotations

import argparse
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "build" / "mutate"


@dataclass(frozen=True)
class Target:
    """A module to mutate, the tests that hold it, and whether the kernels compile it."""

    path: str  # under src/encircle
    tests: tuple[str, ...]  # pytest arguments
    jit: bool  # compiled into the kernels: mutants run with NUMBA_DISABLE_JIT=1


#: The modules, most important first, each with a focused, fast selection of its tests.
TARGETS: tuple[Target, ...] = (
    Target(
        "kernels/barrier.py",
        ("tests/test_kernels_barrier.py", "-k", "not driving"),
        True,
    ),
    Target(
        "safety.py",
        (
            "tests/test_safety.py",
            "tests/test_kernels_barrier.py",
            "-k",
            "not driving and not case1 and not paired and not uses_the_distances"
            " and not safe_starts",
        ),
        True,
    ),
    Target(
        "runtime/keys.py",
        (
            "tests/test_runtime_access.py",
            "tests/test_runtime_security.py",
            "-k",
            "keys or signature or sign or access",
        ),
        False,
    ),
    Target(
        "runtime/messages.py",
        ("tests/test_runtime_access.py", "tests/test_runtime_security.py"),
        False,
    ),
    Target(
        "runtime/clock.py",
        ("tests/test_runtime_access.py", "tests/test_runtime_security.py"),
        False,
    ),
    Target(
        "runtime/transport.py", ("tests/test_runtime_access.py", "tests/test_runtime.py"), False
    ),
    Target("io/run_folder.py", ("tests/test_io.py",), False),
    Target("sweep/store.py", ("tests/test_sweep.py",), False),
    # The per-vehicle rows of the law and of the filter (the runtime's) are tested there.
    Target(
        "control.py",
        (
            "tests/test_control.py",
            "tests/test_runtime.py::test_vehicle_law_stacks_to_the_sampled_law",
            "tests/test_runtime.py::test_vehicle_law_without_any_neighbour_stops",
        ),
        False,
    ),
    Target(
        "filters.py",
        (
            "tests/test_filters.py",
            "tests/test_runtime.py::test_leader_filter_row_stacks_to_the_matrix_filter",
        ),
        False,
    ),
)

#: The operators run (a regular expression each, matched on cosmic-ray's names).
KEEP = (
    r"core/ReplaceBinaryOperator_(Add_Sub|Sub_Add|Mul_Div|Div_Mul|Mul_Add|Add_Mul|Pow_Mul"
    r"|FloorDiv_Div|Mod_FloorDiv|BitAnd_BitOr|BitOr_BitAnd|BitXor_BitOr)$",
    r"core/ReplaceComparisonOperator_(Lt_LtE|LtE_Lt|Gt_GtE|GtE_Gt|Eq_NotEq|NotEq_Eq|Lt_Gt"
    r"|Gt_Lt|LtE_GtE|GtE_LtE|Is_IsNot|IsNot_Is|In_NotIn|NotIn_In)$",
    r"core/NumberReplacer$",
    r"core/Replace(True|False)With(False|True)$",
    r"core/Replace(And|Or)With(Or|And)$",
    r"core/AddNot$",
    r"core/Replace(Break|Continue)With(Continue|Break)$",
    r"core/ReplaceUnaryOperator_(Delete_USub|Delete_Not|USub_UAdd)$",
    r"core/ZeroIterationForLoop$",
)


def _name(target: Target) -> str:
    return target.path.replace("/", ".").removesuffix(".py")


def _copy(dest: Path) -> None:
    """The working tree's tracked and untracked-but-not-ignored files into ``dest``."""
    if dest.exists():
        shutil.rmtree(dest)
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout.split(b"\0")
    for raw in files:
        if not raw:
            continue
        rel = Path(raw.decode())
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _config(target: Target, copy: Path, timeout: float) -> Path:
    tests = " ".join(f"'{a}'" for a in target.tests)
    command = f"{sys.executable} -m pytest -x -q -p no:xdist -p no:cacheprovider {tests}"
    cfg = copy / "cosmic-ray.toml"
    cfg.write_text(
        "[cosmic-ray]\n"
        f'module-path = "src/encircle/{target.path}"\n'
        f"timeout = {timeout}\n"
        "excluded-modules = []\n"
        f'test-command = "{command}"\n\n'
        '[cosmic-ray.distributor]\nname = "local"\n',
        encoding="utf-8",
    )
    return cfg


def _select(db: Path, sample: int | None, seed: int) -> tuple[int, int]:
    """Mark as skipped the mutants of other operators, then all but a sample of the rest;
    returns (all mutants, those to run)."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    keep = [re.compile(k) for k in KEEP]
    with use_db(str(db), WorkDB.Mode.open) as wdb:
        items = list(wdb.pending_work_items)
        wanted = sorted(
            i.job_id
            for i in items
            if all(any(k.match(m.operator_name) for k in keep) for m in i.mutations)
        )
        if sample is not None and sample < len(wanted):
            wanted = sorted(random.Random(seed).sample(wanted, sample))
        chosen = set(wanted)
        wdb.set_multiple_results(
            [i.job_id for i in items if i.job_id not in chosen],
            WorkResult(output="not selected", worker_outcome=WorkerOutcome.SKIPPED),
        )
    return len(items), len(chosen)


def _env(target: Target, copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy / "src") + os.pathsep + str(copy)
    env["CI"] = "1"  # the suite's derandomised Hypothesis profile: the same examples each time
    env["NUMBA_CACHE_DIR"] = str(copy / ".numba-cache")
    if target.jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    return env


def _summary(db: Path, copy: Path, target: Target) -> tuple[dict[str, int], list[str]]:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome

    counts = {"killed": 0, "survived": 0, "incompetent": 0, "pending": 0, "skipped": 0}
    survivors: list[tuple[int, str]] = []
    source = (copy / "src" / "encircle" / target.path).read_text(encoding="utf-8").splitlines()
    with use_db(str(db), WorkDB.Mode.open) as wdb:
        counts["pending"] = sum(1 for _ in wdb.pending_work_items)
        for item, result in wdb.completed_work_items:
            if result.worker_outcome == WorkerOutcome.SKIPPED:
                counts["skipped"] += 1
            elif result.test_outcome == TestOutcome.SURVIVED:
                counts["survived"] += 1
                for m in item.mutations:
                    row = m.start_pos[0]
                    line = source[row - 1].strip() if 0 < row <= len(source) else ""
                    what = f"line {row}: {m.operator_name} #{m.occurrence}: `{line}`"
                    survivors.append((row, what))
            elif result.test_outcome == TestOutcome.INCOMPETENT:
                counts["incompetent"] += 1
            else:  # killed, or the run failed or timed out: the tests noticed
                counts["killed"] += 1
    return counts, [s for _, s in sorted(survivors)]


def run(target: Target, sample: int | None, minutes: float | None, seed: int) -> str:
    name = _name(target)
    copy = OUT / name
    _copy(copy)
    env = _env(target, copy)
    db = copy / "session.sqlite"
    tool = str(Path(sys.executable).with_name("cosmic-ray"))
    # A mutant that loops for ever (a loop bound or a break changed) is stopped and
    # counted killed: the tests of a module take well under a minute unmutated.
    cfg = _config(target, copy, timeout=150.0)
    subprocess.run([tool, "init", str(cfg), str(db)], cwd=copy, env=env, check=True)
    total, chosen = _select(db, sample, seed)
    print(f"[mutate] {target.path}: {chosen} of {total} mutants", flush=True)
    start = time.monotonic()
    proc = subprocess.Popen(
        [tool, "exec", str(cfg), str(db)], cwd=copy, env=env, start_new_session=True
    )
    try:
        proc.wait(timeout=None if minutes is None else 60.0 * minutes)
        stopped = ""
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait()
        stopped = f" (stopped after {minutes:g} min)"
    counts, survivors = _summary(db, copy, target)
    done = counts["killed"] + counts["incompetent"] + counts["survived"]
    rate = 100.0 * (counts["killed"] + counts["incompetent"]) / done if done else float("nan")
    lines = [
        f"### {target.path}{stopped}",
        "",
        f"{total} mutants, {chosen} selected; run {done} in "
        f"{(time.monotonic() - start) / 60:.1f} min: {counts['killed']} killed, "
        f"{counts['incompetent']} incompetent (the mutant does not run: counted killed), "
        f"{counts['survived']} survived, {counts['pending']} pending; "
        f"kill rate {rate:.1f} %.",
        "",
        f"Tests: `{' '.join(target.tests)}`" + (" with NUMBA_DISABLE_JIT=1" if target.jit else ""),
        "",
    ]
    lines += [f"* {s}" for s in survivors] + [""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help="paths under src/encircle (default: all)")
    parser.add_argument("--sample", type=int, default=None, help="mutants per module")
    parser.add_argument("--minutes", type=float, default=None, help="time limit per module")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    known = {t.path: t for t in TARGETS}
    unknown = [m for m in args.modules if m not in known]
    if unknown:
        print(f"mutate: got {unknown}, expected some of {sorted(known)}", file=sys.stderr)
        return 2
    targets = [known[m] for m in args.modules] or list(TARGETS)
    OUT.mkdir(parents=True, exist_ok=True)
    sections = [run(t, args.sample, args.minutes, args.seed) for t in targets]
    report = "## Mutation testing: the last report\n\n" + "\n".join(sections)
    (OUT / "report.md").write_text(report, encoding="utf-8")
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
