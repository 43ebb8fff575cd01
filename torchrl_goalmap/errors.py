"""User-facing errors. The CLI prints them as one line and exits with status 2."""


def first_line(err: BaseException, default: str = "") -> str:
    """The first line of an exception's message (``default`` for an empty one): what a
    one-line error quotes of a failure it reports."""
    lines = str(err).splitlines()
    return lines[0] if lines else default


class GoalmapError(Exception):
    """Base class: bad input from the user (recipe, demonstrations, task, checkpoint)."""


class ConfigError(GoalmapError, ValueError):
    """An unknown recipe key, a wrong type, an unreadable recipe file."""


class DemonstrationsError(GoalmapError, ValueError):
    """A malformed demonstrations file."""


class UnknownTaskError(GoalmapError, ValueError):
    """A task name that is not one of the supported Fetch tasks."""


class CheckpointError(GoalmapError, RuntimeError):
    """A missing or corrupt checkpoint."""


class TrainingStopped(Exception):
    """Training was asked to stop (SIGINT, SIGTERM) and stopped at the end of an update cycle,
    its checkpoint written. Not bad input: the CLI exits with 128 + the signal's number."""

    def __init__(self, signum: int, env_steps: int, checkpointed: bool, at: str | None = None):
        self.at = at or f"{env_steps} env steps"  # where training stood
        super().__init__(f"stopped by signal {signum} at {self.at}")
        self.signum, self.env_steps, self.checkpointed = signum, env_steps, checkpointed


class RunFailed(Exception):
    """A run that started stopped on a failure of a part the user brought (their env raised, a
    value turned non-finite). Not bad input: the CLI prints ``report`` (the user's own error,
    where there is one), then one line with where training stood, the last checkpoint and how
    to resume, and exits with status 1.

    ``where``: where training stood, as a phrase ("in the update cycle ending at 480 env
    steps"); ``note``: what was (not) kept; ``checkpoint``: ``(path, env_steps)`` of the last
    whole checkpoint, or ``None``."""

    def __init__(
        self,
        what: str,
        where: str,
        checkpoint: tuple[str, int] | None,
        report: str = "",
        note: str = "",
    ):
        super().__init__(f"{what} {where}")
        self.what, self.where, self.checkpoint = what, where, checkpoint
        self.report, self.note = report, note
