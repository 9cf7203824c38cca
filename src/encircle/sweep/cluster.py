"""Where a sweep's tasks run: a local Dask cluster, an existing scheduler, or batch jobs.

Three ways to get a :class:`distributed.Client` (:func:`connect`):

* a ``LocalCluster`` of single-threaded worker processes on this machine;
* an existing scheduler, given by address (probed first, so that a wrong
  address fails within :data:`CONNECT_SECONDS`), client or cluster object;
* batch jobs on SLURM or PBS (dask-jobqueue's ``SLURMCluster`` and
  ``PBSCluster``, which take the same arguments), described by a
  :class:`ClusterProfile`: the ``[cluster]`` table of a sweep file, with
  the options of the call on top.

The scheduler of batch jobs listens where the compute nodes can reach it,
off loopback, so it speaks TLS by default with a certificate made for the
run (``Security.temporary``): the workers read it from a private folder
(mode 0700) on the file system the jobs share with this machine
(``shared_dir``, the home folder by default), deleted when the sweep ends.
Before submitting, SLURM is asked whether it would take the job
(``sbatch --test-only``), so a wrong partition or account is one line.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

from ..errors import InputError, SchedulerError
from ..scenario.messages import did_you_mean

__all__ = [
    "CONNECT_SECONDS",
    "ClusterProfile",
    "cluster_profile",
    "connect",
    "job_script",
    "resolve_profile",
]

#: Longest wait for a Dask scheduler given by address to answer, s.
CONNECT_SECONDS = 4.0
#: Seconds between two looks at the batch queue while a sweep runs.
QUEUE_POLL_SECONDS = 2.0
#: Longest wait for the batch system to take the jobs (not to start them), s.
SUBMIT_SECONDS = 120.0

System = Literal["slurm", "pbs"]
_SYSTEMS: tuple[System, ...] = ("slurm", "pbs")
_WALLTIME = re.compile(r"(?:(\d+)-)?(\d{1,3}):([0-5]\d):([0-5]\d)")
_MEMORY = re.compile(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]i?B)\s*", re.IGNORECASE)
_NAME = re.compile(r"[A-Za-z0-9_.\-]+")


@dataclass(frozen=True)
class ClusterProfile:
    """Batch jobs that run a sweep's workers (SLURM or PBS through dask-jobqueue).

    Attributes
    ----------
    system : {"slurm", "pbs"}
        The batch system.
    partition : str or None
        SLURM partition or PBS queue (``-p`` / ``-q``); the site's default if None.
    account : str or None
        Account (project) to charge (``-A``).
    walltime : str
        Time limit of each job, ``[D-]HH:MM:SS``.
    cores : int
        Cores per job.
    memory : str
        Memory per job, e.g. ``"4GB"``.
    jobs : int
        Number of jobs submitted.
    processes : int or None
        Worker processes per job (each single-threaded); ``cores`` if None.
    extra : tuple of str
        Further directives, one per ``#SBATCH`` / ``#PBS`` line, e.g. ``"--exclusive"``.
    interface : str or None
        Network interface of the scheduler and workers (``"ib0"``); the default route if None.
    tls : bool
        TLS between scheduler, workers and this process (a certificate made for the run).
    shared_dir : str or None
        Folder the jobs see too, for the run's certificate; the home folder if None.
    log_dir : str or None
        Folder of the jobs' output files; the batch system's default if None.
    python : str or None
        Python of the workers; this interpreter (``sys.executable``) if None,
        so that the jobs run the same environment.
    """

    system: System = "slurm"
    partition: str | None = None
    account: str | None = None
    walltime: str = "01:00:00"
    cores: int = 1
    memory: str = "2GB"
    jobs: int = 1
    processes: int | None = None
    extra: tuple[str, ...] = ()
    interface: str | None = None
    tls: bool = True
    shared_dir: str | None = None
    log_dir: str | None = None
    python: str | None = None

    @property
    def workers_per_job(self) -> int:
        return self.processes if self.processes is not None else self.cores

    def jobqueue_options(self) -> dict[str, Any]:
        """Keyword arguments of dask-jobqueue's ``SLURMCluster`` / ``PBSCluster``."""
        options: dict[str, Any] = {
            "queue": self.partition,
            "account": self.account,
            "walltime": self.walltime,
            "cores": self.cores,
            "processes": self.workers_per_job,
            "memory": self.memory.replace(" ", ""),
            "job_extra_directives": list(self.extra),
            "python": self.python or sys.executable,
            "job_name": "encircle-sweep",
            # The scheduler's HTTP server (dashboard, health, metrics) has no
            # authentication: no dashboard, and the rest on loopback, any free port.
            "scheduler_options": {"dashboard": False, "dashboard_address": "127.0.0.1:0"},
        }
        if self.interface is not None:
            options["interface"] = self.interface
        if self.log_dir is not None:
            options["log_directory"] = self.log_dir
        return options


#: The keys of a ``[cluster]`` table, in the order of :class:`ClusterProfile`.
PROFILE_KEYS = tuple(f.name for f in fields(ClusterProfile))


def _text(value: Any, path: str, what: str, pattern: re.Pattern[str] | None = None) -> str:
    if not isinstance(value, str) or not value.strip() or "\n" in value or "\r" in value:
        raise InputError(path, f"got {value!r}, expected {what} (one line of text)")
    if pattern is not None and not pattern.fullmatch(value):
        raise InputError(path, f"got {value!r}, expected {what}")
    return value


def _count(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 100_000:
        raise InputError(path, f"got {value!r}, expected a whole number from 1 to 100000")
    return value


def cluster_profile(
    table: Mapping[str, Any], path: str = "cluster", base: ClusterProfile | None = None
) -> ClusterProfile:
    """Validate ``table`` (a ``[cluster]`` table or the options of a call) over ``base``.

    Raises
    ------
    InputError
        One line naming ``path.KEY``: an unknown key (with a "did you mean"),
        or a value of the wrong kind (a walltime not ``[D-]HH:MM:SS``, a
        memory not like ``"4GB"``, a directive with a line break, ...).
    """
    if not isinstance(table, Mapping):
        raise InputError(path, f"got {table!r}, expected a table of cluster settings")
    values: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{path}.{key}"
        if key not in PROFILE_KEYS:
            hint = did_you_mean(key, PROFILE_KEYS, cutoff=0.5) or ";"
            raise InputError(
                where, f"unknown key '{key}'{hint} valid keys: {', '.join(PROFILE_KEYS)}"
            )
        if value is None and key not in ("system", "walltime", "cores", "memory", "jobs", "tls"):
            values[key] = None
        elif key == "system":
            if value not in _SYSTEMS:
                raise InputError(where, f"got {value!r}, expected 'slurm' or 'pbs'")
            values[key] = value
        elif key in ("partition", "account"):
            values[key] = _text(value, where, f"a {key} name", _NAME)
        elif key == "walltime":
            values[key] = _text(value, where, "a time limit [D-]HH:MM:SS, e.g. '01:30:00'")
            if not _WALLTIME.fullmatch(value) or value.strip("0:-") == "":
                raise InputError(
                    where, f"got {value!r}, expected a time limit [D-]HH:MM:SS, e.g. '01:30:00'"
                )
        elif key in ("cores", "jobs", "processes"):
            values[key] = _count(value, where)
        elif key == "memory":
            text = _text(value, where, "a memory per job such as '4GB'")
            match = _MEMORY.fullmatch(text)
            if not match or float(match[1]) <= 0:
                raise InputError(where, f"got {value!r}, expected a memory per job such as '4GB'")
            values[key] = text
        elif key == "extra":
            if isinstance(value, str) or not isinstance(value, list | tuple):
                raise InputError(
                    where, f"got {value!r}, expected a list of directives like ['--exclusive']"
                )
            for i, line in enumerate(value):
                _text(line, f"{where}[{i}]", "one directive such as '--exclusive'")
            values[key] = tuple(value)
        elif key == "tls":
            if not isinstance(value, bool):
                raise InputError(where, f"got {value!r}, expected true or false")
            values[key] = value
        else:  # interface, shared_dir, log_dir, python
            values[key] = _text(value, where, f"a {key.replace('_', ' ')}")
    profile = replace(base or ClusterProfile(), **values)
    if profile.processes is not None and profile.processes > profile.cores:
        raise InputError(
            f"{path}.processes",
            f"got {profile.processes} worker processes, expected at most cores = {profile.cores}",
        )
    return profile


def resolve_profile(
    file_profile: ClusterProfile | None, cluster: ClusterProfile | Mapping[str, Any] | str | bool
) -> ClusterProfile:
    """The batch jobs of a call: the sweep file's profile with the call's choices on top.

    ``cluster`` is ``True`` (the file's profile as it is), a system name
    (``"slurm"``, ``"pbs"``), a mapping of profile keys, or a profile.
    """
    base = file_profile or ClusterProfile()
    if isinstance(cluster, ClusterProfile):
        return cluster
    if cluster is True:
        return base
    if isinstance(cluster, str):
        return cluster_profile({"system": cluster}, "cluster", base)
    if isinstance(cluster, Mapping):
        return cluster_profile(cluster, "cluster", base)
    raise InputError("cluster", f"got {cluster!r}, expected 'slurm', 'pbs' or a table of settings")


# -------------------------------------------------------------------- batch jobs
def _jobqueue_class(system: System) -> Any:
    try:
        import dask_jobqueue
    except ImportError:
        raise SchedulerError(
            "cluster", "running on batch jobs needs dask-jobqueue (pip install 'encircle[cluster]')"
        ) from None
    return dask_jobqueue.SLURMCluster if system == "slurm" else dask_jobqueue.PBSCluster


def job_script(profile: ClusterProfile, scheduler: str = "tls://SCHEDULER:PORT") -> str:
    """The batch script of one job of ``profile``, for a scheduler at ``scheduler``.

    What ``--dry-run`` shows: the same script dask-jobqueue submits, with
    the scheduler's address (known only once it runs) as a placeholder.
    """
    cls = _jobqueue_class(profile.system)
    options = profile.jobqueue_options()
    options.pop("scheduler_options")
    try:
        job = cls.job_cls(scheduler=scheduler, name="encircle-sweep", **options)
    except ValueError as exc:
        raise SchedulerError("cluster", f"dask-jobqueue refused the settings: {exc}") from None
    return str(job.job_script())


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1] if lines else text.strip()


def _tls_files(folder: Path) -> Any:
    """A ``Security`` with a certificate made for this run, its files written to ``folder``.

    One self-signed certificate and key (``Security.temporary``) for every role;
    the workers read the files, so ``folder`` must be on a file system the jobs share.
    """
    from distributed.security import Security

    made = Security.temporary()
    paths = {}
    for name, text in (
        ("ca", made.tls_ca_file),
        ("cert", made.tls_worker_cert),
        ("key", made.tls_worker_key),
    ):
        path = folder / f"{name}.pem"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(text)
        paths[name] = str(path)
    cert, key = paths["cert"], paths["key"]
    return Security(
        tls_ca_file=paths["ca"],
        tls_scheduler_cert=cert,
        tls_scheduler_key=key,
        tls_worker_cert=cert,
        tls_worker_key=key,
        tls_client_cert=cert,
        tls_client_key=key,
        require_encryption=True,
    )


def _test_submission(profile: ClusterProfile) -> None:
    """Ask SLURM whether it would accept the job (``sbatch --test-only``), submitting nothing."""
    with tempfile.NamedTemporaryFile("w", suffix=".sh", prefix="encircle-job-") as script:
        script.write(job_script(profile))
        script.flush()
        try:
            out = subprocess.run(
                ["sbatch", "--test-only", script.name],
                capture_output=True,
                text=True,
                timeout=60,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise SchedulerError("--slurm", f"cannot run sbatch: {exc}") from None
    if out.returncode != 0:
        raise SchedulerError("--slurm", f"sbatch refused the job: {_last_line(out.stderr)}")


@contextlib.contextmanager
def _batch_cluster(profile: ClusterProfile) -> Iterator[Any]:
    """A running jobqueue cluster with ``profile.jobs`` jobs submitted; closed on exit."""
    cls = _jobqueue_class(profile.system)
    submit = "sbatch" if profile.system == "slurm" else "qsub"
    if shutil.which(submit) is None:
        raise SchedulerError(
            f"--{profile.system}", f"cannot submit batch jobs: no '{submit}' command on PATH"
        )
    if profile.system == "slurm":
        _test_submission(profile)
    options = profile.jobqueue_options()
    certificates: Path | None = None
    cluster = None
    try:
        if profile.tls:
            shared = Path(os.path.expanduser(profile.shared_dir or "~"))
            try:
                certificates = Path(tempfile.mkdtemp(prefix=".encircle-tls-", dir=shared))
            except OSError as exc:
                raise SchedulerError(
                    "cluster.shared_dir",
                    f"got {str(shared)!r}, cannot write there: {exc.strerror}",
                ) from None
            options["security"] = _tls_files(certificates)
        try:
            cluster = cls(**options)
        except (OSError, ValueError, RuntimeError) as exc:
            raise SchedulerError("cluster", f"cannot start the scheduler: {exc}") from None
        cluster.scale(jobs=profile.jobs)
        # scale() submits in the background: wait until every job is submitted, so
        # that a refused one is an error now, not a sweep waiting for no workers.
        deadline = time.monotonic() + SUBMIT_SECONDS
        while len(cluster.workers) < profile.jobs and time.monotonic() < deadline:
            time.sleep(0.1)
        if not all(getattr(j, "job_id", None) for j in cluster.workers.values()):
            raise SchedulerError(
                f"--{profile.system}",
                f"{submit} refused the job or did not answer within {SUBMIT_SECONDS:g} s "
                "(its message is in the log above)",
            )
        yield cluster
    finally:
        if cluster is not None:
            # distributed asserts that every job started; one that was refused did not.
            with contextlib.suppress(AssertionError):
                cluster.close()
        if certificates is not None:
            shutil.rmtree(certificates, ignore_errors=True)


def _job_ids(cluster: Any) -> list[str]:
    return [str(j.job_id) for j in cluster.workers.values() if getattr(j, "job_id", None)]


def jobs_alive(system: System, ids: list[str]) -> set[str]:
    """The jobs among ``ids`` still pending or running in the batch queue."""
    if not ids:
        return set()
    if system == "slurm":
        cmd = ["squeue", "--noheader", "--format=%i", f"--jobs={','.join(ids)}"]
    else:
        cmd = ["qstat", *ids]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return set(ids)  # the queue cannot be read now: assume the jobs are alive
    if system == "slurm" and out.returncode != 0 and "Invalid job id" not in out.stderr:
        return set(ids)
    # A job id is the first word of its line (PBS prints "123.server").
    words = {line.split()[0] for line in out.stdout.splitlines() if line.strip()}
    return {i for i in ids if i in words or any(w.split(".")[0] == i for w in words)}


class QueueWatch:
    """Calls ``on_empty`` once every submitted job has left the batch queue.

    A job cancelled (``scancel``) or out of walltime takes its workers with
    it and Dask gives their tasks to the others; when no job is left, the
    sweep would wait for ever, so it stops instead (the tasks stored stay).
    """

    def __init__(self, cluster: Any, system: System, on_empty: Callable[[], None]) -> None:
        self._ids = _job_ids(cluster)
        self._system = system
        self._on_empty = on_empty
        self._stop = threading.Event()
        self.ended = False
        self._thread = threading.Thread(target=self._run, name="encircle-queue-watch", daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(QUEUE_POLL_SECONDS):
            if not jobs_alive(self._system, self._ids):
                self.ended = True
                self._on_empty()
                return

    def __enter__(self) -> QueueWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


# ---------------------------------------------------------------- addresses
async def _identity(address: str, seconds: float) -> str:
    from distributed.comm import connect as comm_connect

    comm = await comm_connect(address, timeout=seconds)
    try:
        await comm.write({"op": "identity", "reply": True})
        reply = await comm.read()
    finally:
        comm.abort()
    return str(reply.get("type", "")) if isinstance(reply, Mapping) else ""


def probe(address: str, seconds: float = CONNECT_SECONDS) -> None:
    """Check within ``seconds`` that a Dask scheduler answers at ``address``.

    Raises
    ------
    SchedulerError
        One line naming the address: not an address, nothing answers (refused,
        unknown host, or a server that stays silent), or not a scheduler.
    """
    where = f"got {address!r}"
    if address.startswith("tls://"):
        raise SchedulerError(
            "scheduler",
            f"{where}: a TLS scheduler needs its certificates; from Python pass "
            "scheduler=distributed.Client(address, security=...)",
        )
    # In a thread with its own event loop: works inside a running loop (Jupyter) too.
    with ThreadPoolExecutor(1) as pool:
        future = pool.submit(asyncio.run, asyncio.wait_for(_identity(address, seconds), seconds))
        try:
            kind = future.result(timeout=seconds + 0.5)
        except (ValueError, TypeError) as exc:
            raise SchedulerError(
                "scheduler",
                f"{where}, expected a Dask scheduler address such as tcp://HOST:8786 ({exc})",
            ) from None
        except (OSError, TimeoutError, FutureTimeout):
            raise SchedulerError(
                "scheduler", f"{where}, no Dask scheduler answered there within {seconds:g} s"
            ) from None
    if kind != "Scheduler":
        raise SchedulerError(
            "scheduler", f"{where}, something answered there but not a Dask scheduler"
        )


# ---------------------------------------------------------------- connect
@dataclass
class Connection:
    """A client, and the batch jobs' queue watch when the workers are batch jobs."""

    client: Any
    watch: Callable[[Callable[[], None]], contextlib.AbstractContextManager[Any]]


@contextlib.contextmanager
def _no_watch(on_empty: Callable[[], None]) -> Iterator[None]:
    yield None


@contextlib.contextmanager
def connect(
    workers: int | None, scheduler: Any, profile: ClusterProfile | None
) -> Iterator[Connection]:
    """A Dask client for the sweep: local, on ``scheduler``, or on the batch jobs of ``profile``.

    Whatever this starts (a local cluster, batch jobs) is stopped on exit.

    Raises
    ------
    SchedulerError
        The scheduler does not answer, the local cluster cannot start, or the
        batch system refuses the jobs.
    """
    from distributed import Client, LocalCluster

    if profile is not None:
        with _batch_cluster(profile) as cluster, Client(cluster) as client:
            system = profile.system

            def watch(on_empty: Callable[[], None]) -> QueueWatch:
                return QueueWatch(cluster, system, on_empty)

            yield Connection(client, watch)
        return
    if scheduler is None:
        try:
            local = LocalCluster(
                n_workers=workers or os.cpu_count() or 1,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
            )
        except (OSError, TimeoutError) as exc:
            raise SchedulerError("workers", f"cannot start a local Dask cluster: {exc}") from None
        with local, Client(local) as client:
            yield Connection(client, _no_watch)
        return
    if isinstance(scheduler, Client):
        yield Connection(scheduler, _no_watch)
        return
    if not isinstance(scheduler, str):
        # A cluster object: its client carries the cluster's security settings.
        with Client(scheduler) as client:
            yield Connection(client, _no_watch)
        return
    probe(scheduler)
    try:
        client = Client(scheduler, timeout=f"{CONNECT_SECONDS}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(
            "scheduler", f"got {scheduler!r}, cannot connect to a Dask scheduler there: {exc}"
        ) from None
    with client:
        yield Connection(client, _no_watch)
