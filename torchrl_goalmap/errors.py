"""User-facing errors. The CLI prints them as one line and exits with status 2."""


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
