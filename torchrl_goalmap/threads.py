"""Torch threads of a training process, shared with the other runs on the machine.

Torch's CPU build starts one intra-op thread per core in every process. Two runs side by side
on two cores then run four busy threads on two cores, and OpenMP threads that wait for a
descheduled partner spin: each run goes an order of magnitude slower than alone
(benchmarks/concurrent_runs.py). So each run of this library registers itself in a per-user
directory (a file it holds a lock on while it lives) and takes an equal share of the cores it
may use (its CPU affinity): ``max(1, cores // live runs)``, less the cores its asynchronous
collector workers keep busy. The share is checked again at every update cycle, so a run that
started alone gives cores up when a second starts, and takes them back when that one ends. A
run paused by a signal (SIGSTOP, ^Z) holds no core and is not counted until it goes on.

What overrides the share: the recipe's ``collector.learner_threads``, or ``OMP_NUM_THREADS`` set
in the environment (the user's own choice for the whole process); either is kept as it is.
"""

from __future__ import annotations

import fcntl
import os
import sys
import tempfile
import uuid
from pathlib import Path

import torch

ENV_VARIABLE = "OMP_NUM_THREADS"


def usable_cores() -> int:
    """The cores this process may run on (its affinity; the machine's count elsewhere)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def registry_dir() -> Path:
    """Where the live runs of this user register (one lock file per run)."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"torchrl_goalmap-{uid}" / "runs"


class RunRegistry:
    """A run's entry among the live runs: a file named by its pid, locked while it lives.
    A file whose lock can be taken belongs to a process that has ended, and is removed."""

    def __init__(self, directory: Path | None = None):
        self.directory = directory or registry_dir()
        self._file = None

    def __enter__(self) -> RunRegistry:
        self.directory.mkdir(parents=True, exist_ok=True)
        # one entry per run, several runs to a process allowed
        name = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self._file = open(self.directory / name, "w")  # noqa: SIM115 - held open
        fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            path = Path(self._file.name)
            self._file.close()
            path.unlink(missing_ok=True)
            self._file = None

    def live(self) -> int:
        """How many registered runs are alive and not paused, this one included (at least 1)."""
        count = 0
        for path in self.directory.iterdir():
            try:
                with open(path) as f:
                    try:
                        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except BlockingIOError:
                        count += not _paused(path.name.split("-")[0])
                        continue
                path.unlink(missing_ok=True)  # its process is gone
            except OSError:
                continue
        return max(count, 1)


def _paused(pid: str) -> bool:
    """The process is stopped by a signal (its state in ``/proc``: ``T``); ``False`` where that
    cannot be read (another OS, another pid namespace)."""
    try:
        stat = Path(f"/proc/{int(pid)}/stat").read_text()
    except (OSError, ValueError):
        return False
    return stat.rpartition(")")[2].split()[:1] in (["T"], ["t"])


class ThreadShare:
    """The learner's torch threads: ``fixed`` (the recipe's ``collector.learner_threads``), the
    environment's ``OMP_NUM_THREADS``, or an equal share of the usable cores among the live runs
    (less ``busy_cores``: asynchronous collector workers that keep stepping during updates).

    Use as a context manager around the run (it sets the share, silently: a run refused
    before training says only why); :meth:`refresh` once per update cycle, the first of which
    says what was chosen.
    """

    def __init__(self, fixed: int = 0, busy_cores: int = 0, registry: RunRegistry | None = None):
        self.fixed, self.busy_cores = fixed, busy_cores
        self.registry = registry or RunRegistry()
        self.threads, self._said = 0, False
        self.source = (
            "collector.learner_threads"
            if fixed
            else ENV_VARIABLE
            if os.environ.get(ENV_VARIABLE)
            else "shared"
        )

    def __enter__(self) -> ThreadShare:
        if self.source == "shared":
            self.registry.__enter__()
        self.threads = self.wanted()[0]
        torch.set_num_threads(self.threads)
        return self

    def __exit__(self, *exc) -> None:
        if self.source == "shared":
            self.registry.__exit__(*exc)

    def wanted(self) -> tuple[int, str]:
        """The thread count, and why, as one phrase."""
        if self.source == "collector.learner_threads":
            return self.fixed, "collector.learner_threads"
        if self.source == ENV_VARIABLE:
            return torch.get_num_threads(), f"{ENV_VARIABLE}={os.environ[ENV_VARIABLE]}"
        cores, runs = usable_cores(), self.registry.live()
        free = max(1, cores - self.busy_cores)
        n = max(1, free // runs)
        others = f"{runs - 1} other goalmap run{'s' if runs > 2 else ''}" if runs > 1 else "alone"
        workers = f", {self.busy_cores} for async workers" if self.busy_cores else ""
        return n, f"{cores} usable cores{workers}, {others}"

    def refresh(self) -> int:
        """Sets torch's threads to the current share; the first call, and a change, is one
        line."""
        n, why = self.wanted()
        if n != self.threads or not self._said:
            torch.set_num_threads(n)
            print(f"goalmap: learner on {n} torch thread(s) ({why})", file=sys.stderr)
            self.threads, self._said = n, True
        return n
