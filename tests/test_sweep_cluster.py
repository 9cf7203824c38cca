"""Sweeps on real clusters: the command-line Dask cluster, and SLURM batch jobs on one node.

The SLURM tests start a single-node SLURM of their own (Debian's slurm-wlm and
munge): a ``slurm.conf`` with this machine as the only node, a munge key,
``munged``, ``slurmctld`` and ``slurmd``, all stopped at the end whatever
happens. They are skipped only when those programs are missing, and fail
instead under CI (``CI=1``), where ``.ci/run`` installs them.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import xarray as xr
from typer.testing import CliRunner

import encircle
from encircle import InputError, load_sweep
from encircle.cli import app
from encircle.sweep import load_sweep_spec
from encircle.sweep.cluster import ClusterProfile, cluster_profile, job_script

runner = CliRunner()
SRC = str(Path(encircle.__file__).parents[1])
ENV = {
    **os.environ,
    "PYTHONPATH": SRC,
    "PATH": os.pathsep.join([os.environ.get("PATH", ""), "/usr/sbin", "/sbin"]),
}
CLI = [sys.executable, "-c", "import sys; from encircle.cli import entry; sys.exit(entry())"]

# 12 cells of one task (4 trials, ~0.2 s each): long enough to cancel a job mid-sweep.
SWEEP = """\
base = "paper-sim-case1"
trials = 4
seed = 7
[set]
duration = 10.0
dt = 0.002
[axes]
"filter.gain" = [1.0, 5.0, 10.0]
"sensor.covariance" = [0.001, 0.003, 0.01, 0.03]
"""
N_TASKS = 12


def results(ds: xr.Dataset) -> xr.Dataset:
    out = ds.drop_vars(["done"])
    out.attrs = {}
    return out


#: Where Debian puts the daemons, also when the PATH lacks the sbin folders.
SEARCH_PATH = ENV["PATH"]


def _need(programs: tuple[str, ...], what: str) -> None:
    missing = [p for p in programs if shutil.which(p, path=SEARCH_PATH) is None]
    if missing:
        message = f"{what}: {', '.join(missing)} not installed (.ci/run installs them)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in reversed(procs):
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in reversed(procs):
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> xr.Dataset:
    folder = tmp_path_factory.mktemp("reference")
    path = folder / "sweep.toml"
    path.write_text(SWEEP, encoding="utf-8")
    return encircle.sweep(path, folder / "out", workers=0)


# ------------------------------------------------------------ dask scheduler + workers
@pytest.fixture(scope="module")
def dask_cli_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``dask scheduler`` and two ``dask worker`` processes on loopback; the address."""
    folder = tmp_path_factory.mktemp("dask-cli")
    info = folder / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    quiet = {"env": ENV, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [
        subprocess.Popen(
            [
                *dask,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(info),
            ],
            **quiet,  # type: ignore[call-overload]
        )
    ]
    try:
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        *dask,
                        "worker",
                        "--scheduler-file",
                        str(info),
                        "--nthreads",
                        "1",
                        "--host",
                        "127.0.0.1",
                        "--no-dashboard",
                    ],
                    **quiet,  # type: ignore[call-overload]
                )
            )
        from distributed import Client

        deadline = time.monotonic() + 60
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        with Client(scheduler_file=str(info), timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
            address = client.scheduler.address
        yield address
    finally:
        _stop(procs)


def test_scheduler_address_of_the_command_line_cluster(
    tmp_path: Path, dask_cli_cluster: str, reference: xr.Dataset
) -> None:
    from distributed import Client

    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP, encoding="utf-8")
    res = runner.invoke(
        app,
        [
            "sweep",
            str(path),
            "--out",
            str(tmp_path / "out"),
            "--scheduler",
            dask_cli_cluster,
            "-q",
            "--no-figures",
        ],
    )
    assert res.exit_code == 0, res.output
    xr.testing.assert_identical(results(load_sweep(tmp_path / "out")), results(reference))
    with Client(dask_cli_cluster) as client:
        # The tasks ran on the two worker processes, not here.
        assert len(client.scheduler_info()["workers"]) == 2
        assert os.getpid() not in client.run(os.getpid).values()


@pytest.fixture
def silent_listener() -> Iterator[str]:
    """A TCP port that accepts connections and never answers."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        server.close()


@pytest.mark.parametrize(
    ("address", "expected"),
    [
        ("tcp://127.0.0.1:1", "no Dask scheduler answered there within 4 s"),
        ("SILENT", "no Dask scheduler answered there within 4 s"),
        ("nosuchhost.invalid:8786", "no Dask scheduler answered there within 4 s"),
        ("xyz://127.0.0.1:1", "expected a Dask scheduler address such as tcp://HOST:8786"),
        ("127.0.0.1", "expected a Dask scheduler address such as tcp://HOST:8786"),
    ],
    ids=["refused", "silent", "unknown-host", "scheme", "no-port"],
)
def test_wrong_scheduler_address_fails_within_5_s(
    tmp_path: Path, silent_listener: str, address: str, expected: str
) -> None:
    address = silent_listener if address == "SILENT" else address
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP.replace("[1.0, 5.0, 10.0]", "[1.0]"), encoding="utf-8")
    start = time.monotonic()
    res = runner.invoke(
        app, ["sweep", str(path), "--out", str(tmp_path / "out"), "--scheduler", address]
    )
    elapsed = time.monotonic() - start
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines == [f"error: scheduler: got {address!r}, {expected}"] or (
        len(lines) == 1 and lines[0].startswith(f"error: scheduler: got {address!r}, {expected}")
    ), res.stderr
    assert elapsed <= 5.0, elapsed
    assert not (tmp_path / "out").exists()  # nothing written before connecting


# ------------------------------------------------------------ profiles (no SLURM needed)
@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            {"partiton": "debug"},
            "cluster.partiton: unknown key 'partiton'; did you mean 'partition'?",
        ),
        ({"walltime": "5min"}, "cluster.walltime: got '5min', expected a time limit [D-]HH:MM:SS"),
        ({"walltime": "00:00:00"}, "cluster.walltime: got '00:00:00', expected a time limit"),
        ({"memory": "lots"}, "cluster.memory: got 'lots', expected a memory per job such as '4GB'"),
        ({"cores": 0}, "cluster.cores: got 0, expected a whole number from 1 to 100000"),
        ({"jobs": 2.5}, "cluster.jobs: got 2.5, expected a whole number from 1 to 100000"),
        (
            {"cores": 2, "processes": 3},
            "cluster.processes: got 3 worker processes, expected at most cores = 2",
        ),
        (
            {"extra": "--exclusive"},
            "cluster.extra: got '--exclusive', expected a list of directives",
        ),
        (
            {"extra": ["--x\n#SBATCH --y"]},
            "cluster.extra[0]: got '--x\\n#SBATCH --y', expected one directive",
        ),
        ({"partition": "a b"}, "cluster.partition: got 'a b', expected a partition name"),
        ({"system": "lsf"}, "cluster.system: got 'lsf', expected 'slurm' or 'pbs'"),
        ({"tls": "yes"}, "cluster.tls: got 'yes', expected true or false"),
    ],
)
def test_bad_cluster_settings_are_one_line(
    tmp_path: Path, table: dict[str, Any], message: str
) -> None:
    with pytest.raises(InputError) as info:
        cluster_profile(table)
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)
    # The same from a sweep file, through the command: one line, exit 2, nothing written.
    lines = [f"{k} = {_toml(v)}" for k, v in table.items()]
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP + "[cluster]\n" + "\n".join(lines) + "\n", encoding="utf-8")
    res = runner.invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out"), "--slurm"])
    assert res.exit_code == 2, res.output
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("error: cluster."), res.stderr
    assert not (tmp_path / "out").exists()


def _toml(value: Any) -> str:
    import json

    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value)


def test_cluster_table_with_options_on_top_gives_the_job_script(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    table = '[cluster]\npartition = "short"\ncores = 4\nmemory = "8GB"\njobs = 3\nextra = ["--exclusive"]\n'
    path.write_text(SWEEP + table, encoding="utf-8")
    spec = load_sweep_spec(path)
    assert spec.cluster == ClusterProfile(
        partition="short", cores=4, memory="8GB", jobs=3, extra=("--exclusive",)
    )
    # The [cluster] table is where the sweep runs, not what it computes.
    plain = tmp_path / "plain.toml"
    plain.write_text(SWEEP, encoding="utf-8")
    assert load_sweep_spec(plain).digest == spec.digest
    res = runner.invoke(
        app,
        [
            "sweep",
            str(path),
            "--dry-run",
            "--slurm",
            "--partition",
            "long",
            "--walltime",
            "02:00:00",
            "--account",
            "proj1",
            "--job-extra",
            "--constraint=avx2",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "3 SLURM job(s) of 4 worker(s)" in res.output
    for line in (
        "#SBATCH -p long",
        "#SBATCH -A proj1",
        "#SBATCH --cpus-per-task=4",
        "#SBATCH -t 02:00:00",
        "#SBATCH --constraint=avx2",
    ):
        assert line in res.output, res.output
    assert "--exclusive" not in res.output  # --job-extra replaces the table's list
    assert f"{sys.executable} -m distributed.cli.dask_worker" in res.output
    pbs = job_script(ClusterProfile(system="pbs", partition="workq", cores=2, memory="4GB"))
    assert "#PBS -q workq" in pbs and "ncpus=2" in pbs


def test_batch_options_need_a_batch_system(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP, encoding="utf-8")
    out = ["--out", str(tmp_path / "out")]
    res = runner.invoke(app, ["sweep", str(path), *out, "--jobs", "2"])
    assert res.exit_code == 2 and res.stderr.startswith("error: --jobs: a batch-job option"), (
        res.output
    )
    res = runner.invoke(
        app, ["sweep", str(path), *out, "--slurm", "--scheduler", "tcp://127.0.0.1:1"]
    )
    assert res.exit_code == 2 and "got --scheduler and --slurm" in res.stderr, res.output
    monkeypatch.setenv("PATH", str(tmp_path))
    res = runner.invoke(app, ["sweep", str(path), *out, "--slurm"])
    assert res.exit_code == 2, res.output
    assert (
        res.stderr.strip()
        == "error: --slurm: cannot submit batch jobs: no 'sbatch' command on PATH"
    )
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------- a real SLURM
SLURM_PROGRAMS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _slurm_conf(folder: Path, host: str, munge_socket: Path) -> str:
    ports = (_free_port(), _free_port())
    cpus = max(2, os.cpu_count() or 2)
    return f"""\
ClusterName=encircletest
SlurmctldHost={host}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={munge_socket}
CredType=cred/munge
StateSaveLocation={folder}/state
SlurmdSpoolDir={folder}/spool
SlurmctldPidFile={folder}/slurmctld.pid
SlurmdPidFile={folder}/slurmd.pid
SlurmctldPort={ports[0]}
SlurmdPort={ports[1]}
SlurmctldLogFile={folder}/slurmctld.log
SlurmdLogFile={folder}/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName={host} CPUs={cpus} RealMemory=4000 State=UNKNOWN
PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP
"""


@pytest.fixture(scope="session")
def slurm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """A single-node SLURM of this machine; the environment its commands need."""
    _need(SLURM_PROGRAMS, "a single-node SLURM")
    folder = tmp_path_factory.mktemp("slurm")
    for sub in ("state", "spool", "munge"):
        (folder / sub).mkdir(mode=0o700)
    host = subprocess.run(["hostname", "-s"], capture_output=True, text=True, check=True)
    host_name = host.stdout.strip()
    key = folder / "munge" / "munge.key"
    key.write_bytes(os.urandom(1024))
    key.chmod(0o400)
    munge_socket = folder / "munge" / "munge.sock"
    conf = folder / "slurm.conf"
    conf.write_text(_slurm_conf(folder, host_name, munge_socket), encoding="utf-8")
    env = {**ENV, "SLURM_CONF": str(conf)}
    logs = (folder / "daemons.log").open("wb")
    daemon = {"env": env, "stdout": logs, "stderr": subprocess.STDOUT}
    procs: list[subprocess.Popen[bytes]] = []
    saved = os.environ.get("SLURM_CONF")
    try:
        m = folder / "munge"
        procs.append(
            subprocess.Popen(
                [
                    "munged",
                    "--foreground",
                    "--force",
                    f"--key-file={key}",
                    f"--socket={munge_socket}",
                    f"--log-file={m}/munged.log",
                    f"--pid-file={m}/munged.pid",
                    f"--seed-file={m}/seed",
                ],
                **daemon,  # type: ignore[call-overload]
            )
        )
        _wait_for(lambda: munge_socket.exists(), 20, "munged")
        procs.append(subprocess.Popen(["slurmctld", "-D", "-i", "-f", str(conf)], **daemon))  # type: ignore[call-overload]
        procs.append(subprocess.Popen(["slurmd", "-D", "-f", str(conf)], **daemon))  # type: ignore[call-overload]

        def idle() -> bool:
            out = subprocess.run(
                ["sinfo", "-h", "-o", "%t"], env=env, capture_output=True, text=True
            )
            return out.stdout.strip() == "idle"

        _wait_for(idle, 60, "the SLURM node")
        os.environ["SLURM_CONF"] = str(conf)
        yield env
    finally:
        subprocess.run(["scancel", "--partition=debug"], env=env, capture_output=True, check=False)
        _stop(procs)
        logs.close()
        if saved is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = saved


def _wait_for(ready: Any, seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not ready():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} did not start within {seconds} s")
        time.sleep(0.2)


class Queue:
    """Watches ``squeue`` from a thread: every (job id, name, state) seen."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.seen: set[tuple[str, str, str]] = set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def now(self) -> list[tuple[str, str, str]]:
        out = subprocess.run(
            ["squeue", "--noheader", "--format=%i|%j|%T"],
            env=self.env,
            capture_output=True,
            text=True,
        )
        return [tuple(ln.split("|")) for ln in out.stdout.split()]  # type: ignore[misc]

    def _run(self) -> None:
        while not self.stop.wait(0.2):
            self.seen.update(self.now())

    def running(self) -> list[str]:
        return sorted(
            {i for i, name, state in self.seen if state == "RUNNING" and name == "encircle-sweep"}
        )


@contextlib.contextmanager
def watching(env: dict[str, str]) -> Iterator[Queue]:
    """A :class:`Queue` polling ``squeue`` for as long as the block runs."""
    queue = Queue(env)
    queue.thread.start()
    try:
        yield queue
    finally:
        queue.stop.set()
        queue.thread.join()


def _sweep_file(folder: Path, jobs: int) -> Path:
    path = folder / "sweep.toml"
    table = (
        '[cluster]\npartition = "debug"\ncores = 1\nmemory = "1GB"\nwalltime = "00:10:00"\n'
        f'jobs = {jobs}\ninterface = "lo"\nshared_dir = "{folder}"\nlog_dir = "{folder / "jobs"}"\n'
    )
    path.write_text(SWEEP + table, encoding="utf-8")
    return path


def _cancel_after(
    out: Path, stored: int, queue: Queue, env: dict[str, str], state: dict[str, Any]
) -> None:
    """Cancel the first running job once ``stored`` tasks are stored."""
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        cells = out / "cells"
        n = len(list(cells.glob("*.npz"))) if cells.exists() else 0
        if n >= stored and queue.running():
            victim = queue.running()[0]
            subprocess.run(["scancel", victim], env=env, check=True)
            state.update(victim=victim, stored=n)
            return
        time.sleep(0.01)


def _run_cli(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_slurm_jobs_survive_a_cancelled_job(
    tmp_path: Path, slurm: dict[str, str], reference: xr.Dataset
) -> None:
    path = _sweep_file(tmp_path, jobs=2)
    out = tmp_path / "out"
    state: dict[str, Any] = {}
    with watching(slurm) as queue:
        killer = threading.Thread(target=_cancel_after, args=(out, 2, queue, slurm, state))
        killer.start()
        res = _run_cli(
            ["sweep", str(path), "--out", str(out), "--slurm", "-q", "--no-figures"],
            slurm,
            tmp_path,
        )
        killer.join()
        ours = {i for i, name, _ in queue.seen if name == "encircle-sweep"}
    assert res.returncode == 0, res.stderr
    assert len(ours) == 2, queue.seen  # two batch jobs appeared in squeue
    assert state.get("stored", N_TASKS) < N_TASKS, "the sweep finished before a job was cancelled"
    # The other job's worker finished the cancelled job's tasks: the numbers of the sweep in process.
    xr.testing.assert_identical(results(load_sweep(out)), results(reference))
    # The sweep cancels its jobs when it ends, and deletes the run's certificate.
    _wait_for(
        lambda: not {i for i, n, _ in queue.now() if n == "encircle-sweep"}, 30, "the jobs' end"
    )
    assert not list(tmp_path.glob(".encircle-tls-*"))


def test_slurm_every_job_cancelled_then_rerun_completes_the_rest(
    tmp_path: Path, slurm: dict[str, str], reference: xr.Dataset
) -> None:
    path = _sweep_file(tmp_path, jobs=2)
    out = tmp_path / "out"
    args = ["sweep", str(path), "--out", str(out), "--slurm", "--jobs", "1", "-q", "--no-figures"]
    state: dict[str, Any] = {}
    with watching(slurm) as queue:
        killer = threading.Thread(target=_cancel_after, args=(out, 2, queue, slurm, state))
        killer.start()
        first = _run_cli(args, slurm, tmp_path)
        killer.join()
        ours = {i for i, name, _ in queue.seen if name == "encircle-sweep"}
    assert len(ours) == 1, queue.seen  # --jobs 1 on top of the table's jobs = 2
    assert first.returncode == 2, first.stderr
    err = [ln for ln in first.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("error: every batch job ended"), first.stderr
    before = {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.npz")}
    assert 2 <= len(before) < N_TASKS, "the sweep finished before its job was cancelled"
    assert not (out / "sweep.nc").exists()
    second = _run_cli(args, slurm, tmp_path)
    assert second.returncode == 0, second.stderr
    after = {p.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*.npz")}
    assert len(after) == N_TASKS
    assert {k: after[k] for k in before} == before  # only the missing tasks were computed
    xr.testing.assert_identical(results(load_sweep(out)), results(reference))
