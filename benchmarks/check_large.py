"""Time ``encircle check`` on a 10,000-vehicle ring with 100 leaders in sampled mode.

The scenario is written to a temporary file and checked by the real command
in a child process (``python -m encircle.cli check FILE --json --record metrics``), so the time
includes the start of the interpreter, the validation of 10,000 edges, the
run-size check and the whole analysis. The sampled loop's margin comes from
its closed form (two sparse extreme eigenvalues), not from a scan of dense
20,000 x 20,000 eigenvalue problems. Part of ``make bench`` (the ``check-large``
case of ``benchmarks/run.py``, target: under 10 s); alone it prints one JSON line::

    python benchmarks/check_large.py [--vehicles 10000] [--leaders 100]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def ring_scenario(vehicles: int, leaders: int) -> str:
    """TOML of an undirected ring whose every (vehicles / leaders)-th vehicle sees the target.

    The sample period is below the ring's largest stable one, so the check
    accepts the scenario and reports the margin.
    """
    step = vehicles // leaders
    edges = [f'["target", {i}]' for i in range(1, vehicles + 1, step)]
    edges += [f"[{i}, {i % vehicles + 1}]" for i in range(1, vehicles + 1)]
    return "\n".join(
        [
            f'name = "ring-{vehicles}"',
            'mode = "sampled"',
            "duration = 0.1",
            "dt = 0.0001",
            "sample_period = 0.0001",
            "[vehicles]",
            f"count = {vehicles}",
            "[filter]",
            "enabled = true",
            "[sensor]",
            "covariance = 0.01",
            "period = 0.01",
            "[graph]",
            "undirected = true",
            f"edges = [{', '.join(edges)}]",
            "",
        ]
    )


def measure(vehicles: int = 10_000, leaders: int = 100) -> dict[str, Any]:
    """Check the ring of ``vehicles`` with ``leaders`` leaders in a child process; the figures."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ring.toml"
        path.write_text(ring_scenario(vehicles, leaders), encoding="utf-8")
        command = [
            sys.executable,
            "-m",
            "encircle.cli",
            "check",
            str(path),
            "--json",
            "--record",
            "metrics",
        ]
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        seconds = time.perf_counter() - start
    doc = json.loads(done.stdout) if done.stdout.strip() else {"error": done.stderr.strip()}
    analysis = doc.get("analysis", {})
    return {
        "case": "check_large",
        "vehicles": vehicles,
        "leaders": leaders,
        "exit_code": done.returncode,
        "seconds": round(seconds, 3),
        "sampled_spectral_radius": analysis.get("sampled_spectral_radius"),
        "max_stable_sample_period_s": analysis.get("max_stable_sample_period"),
        "eigenvalue_ranges": analysis.get("eigenvalue_ranges"),
        "error": doc.get("error"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=10_000)
    parser.add_argument("--leaders", type=int, default=100)
    args = parser.parse_args()
    print(json.dumps(measure(args.vehicles, args.leaders)))


if __name__ == "__main__":
    main()
