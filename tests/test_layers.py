"""The package's import graph: no cycle anywhere, and the layer contract of pyproject.toml.

Both read the graph that grimp (import-linter's engine) builds from the
source, which counts imports inside functions and under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import grimp
import networkx as nx

ROOT = Path(__file__).resolve().parents[1]


def _graph() -> nx.DiGraph:
    g = grimp.build_graph("encircle", cache_dir=None)
    out = nx.DiGraph()
    for module in g.modules:
        out.add_node(module)
        for imported in g.find_modules_directly_imported_by(module):
            out.add_edge(module, imported)
    return out


def test_no_import_cycle() -> None:
    g = _graph()
    if not nx.is_directed_acyclic_graph(g):
        cycle = [a for a, _ in nx.find_cycle(g)]
        raise AssertionError("import cycle: " + " -> ".join([*cycle, cycle[0]]))


def test_layer_contract() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "importlinter.cli", "--no-cache"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]


def test_a_runtime_agent_loads_no_numba() -> None:
    # A Zenoh agent (one process per vehicle) runs its own NumPy arithmetic: neither the
    # compiled kernels nor Numba itself until its safety filter first solves.
    code = "import sys, encircle.runtime.agent; print(sorted(m for m in sys.modules if m.split('.')[0] == 'numba' or m.startswith('encircle.kernels')))"
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert run.stdout.strip() == "[]", run.stdout
