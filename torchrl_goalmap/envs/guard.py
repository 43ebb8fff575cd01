"""A user's env that raises, reported as the user's own error.

An exception in an env's ``reset`` or ``step`` travels up through gymnasium, TorchRL's wrapper
and collector (from a worker process, through its pipe; from a Ray actor, through Ray) before it
reaches the learner, and arrives there wrapped, or not at all ("worker died"). So the env is
guarded where it runs: :class:`EnvGuard`, the innermost wrapper of every env the library makes,
catches what the env raises, keeps the frames of the user's code (none of gymnasium's, TorchRL's,
torch's or this library's), and both raises it on as :class:`EnvRaised` and, where the learner
named a report directory (:data:`REPORT_DIR`, inherited by worker processes and passed to Ray
actors), writes the report there. The learner turns either into one report
(:func:`env_report`).
"""

from __future__ import annotations

import os
import sysconfig
import traceback
import uuid
from pathlib import Path

import gymnasium as gym

import torchrl_goalmap

REPORT_DIR = "GOALMAP_ENV_REPORTS"  # the environment variable naming the report directory
WORKER_EXIT_STATUS = 3  # a collector process whose env raised, its report written
_LIBRARY_ROOTS = tuple(
    str(Path(p).resolve())
    for p in {
        sysconfig.get_paths()["purelib"],
        sysconfig.get_paths()["platlib"],
        sysconfig.get_paths()["stdlib"],
        str(Path(torchrl_goalmap.__file__).parent),
    }
)


def user_frames(err: BaseException) -> list[traceback.FrameSummary]:
    """The frames of ``err``'s traceback outside the installed packages, the standard library
    and this library: the user's own code (where there is none — an env installed as a
    package — the frame that raised)."""
    frames = traceback.extract_tb(err.__traceback__)
    own = [f for f in frames if not str(Path(f.filename).resolve()).startswith(_LIBRARY_ROOTS)]
    return own or frames[-1:]


def format_report(err: BaseException, where: str) -> str:
    """A traceback of the user's frames only, then the exception, as Python prints one."""
    lines = ["Traceback (the env's own code):\n"]
    lines += traceback.format_list(user_frames(err))
    lines += traceback.format_exception_only(type(err), err)
    return "".join(lines).rstrip("\n") + f"\n(raised in the env's {where})"


class EnvRaised(RuntimeError):
    """The env raised: ``report`` is its own error with its user frames; ``summary`` one line.
    Built from strings only, so that it survives a process boundary."""

    def __init__(self, summary: str, report: str):
        super().__init__(summary, report)
        self.summary, self.report = summary, report

    def __str__(self) -> str:
        return self.summary


_WORKER = {"exit": False}  # set in a collector process (local or Ray) by mark_worker_process


def mark_worker_process() -> None:
    """This process is a collector worker: an env that raises here writes its report and ends
    the process quietly (its traceback, through TorchRL's worker loop, would otherwise print
    beside the learner's report); the learner finds the report and says it once."""
    _WORKER["exit"] = True


class EnvGuard(gym.Wrapper):
    """Turns an exception of the wrapped env's ``reset`` or ``step`` into :class:`EnvRaised`,
    written to the report directory as well where one is named. It holds no state: a
    checkpoint's env state is keyed as without it (``snapshot_transparent``)."""

    snapshot_transparent = True

    def reset(self, **kwargs):
        try:
            return self.env.reset(**kwargs)
        except Exception as err:  # noqa: BLE001 - whatever a user's env raises
            raise self._raised(err, "reset") from None

    def step(self, action):
        try:
            return self.env.step(action)
        except Exception as err:  # noqa: BLE001 - whatever a user's env raises
            raise self._raised(err, "step") from None

    def _raised(self, err: BaseException, where: str) -> EnvRaised:
        summary = f"the env raised {type(err).__name__} in {where}: {err}".splitlines()[0]
        report = format_report(err, where)
        directory = os.environ.get(REPORT_DIR)
        written = False
        if directory and Path(directory).is_dir():
            name = f"{os.getpid()}-{uuid.uuid4().hex[:8]}.txt"
            try:
                (Path(directory) / name).write_text(f"{summary}\n{report}")
                written = True
            except OSError:
                pass  # the report still travels with the exception where it can
        if written and _WORKER["exit"]:
            os._exit(WORKER_EXIT_STATUS)
        return EnvRaised(summary, report)


def env_report(err: BaseException, directory: str | Path | None) -> tuple[str, str] | None:
    """``(summary, report)`` of the env error behind ``err``: an :class:`EnvRaised` in its chain
    of causes, else the first report a process wrote to ``directory``; ``None``: no env raised
    (the failure is someone else's)."""
    seen = err
    while seen is not None:
        if isinstance(seen, EnvRaised):
            return seen.summary, seen.report
        seen = seen.__cause__ or seen.__context__
    if directory is not None and Path(directory).is_dir():
        for path in sorted(Path(directory).glob("*.txt")):
            summary, _, report = path.read_text().partition("\n")
            return summary, report
    return None


REPORTS_PREFIX = "goalmap-env-reports-"


class env_reports:
    """A report directory for the run's envs: named in the environment (so that collector
    processes started inside inherit it, and Ray actors are passed it), removed on exit. Its
    name holds the run's pid, so that the directory of a run killed before it could remove its
    own (SIGKILL) is removed by the next run that starts."""

    def __enter__(self) -> Path:
        import tempfile

        self._previous = os.environ.get(REPORT_DIR)
        root = Path(tempfile.gettempdir())
        _remove_orphaned_reports(root)
        self.path = Path(tempfile.mkdtemp(prefix=f"{REPORTS_PREFIX}{os.getpid()}-", dir=root))
        os.environ[REPORT_DIR] = str(self.path)
        return self.path

    def __exit__(self, *exc) -> None:
        import shutil

        if self._previous is None:
            os.environ.pop(REPORT_DIR, None)
        else:
            os.environ[REPORT_DIR] = self._previous
        shutil.rmtree(self.path, ignore_errors=True)


def _remove_orphaned_reports(root: Path) -> None:
    """Removes the report directories under ``root`` whose run's process has ended."""
    import shutil

    for path in root.glob(f"{REPORTS_PREFIX}*-*"):
        pid = path.name[len(REPORTS_PREFIX) :].split("-")[0]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(path, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True
