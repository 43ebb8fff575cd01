"""User parts named in a recipe by import path: ``module:callable`` (``module:Class.method`` too).

A recipe names a user's actor, critic, action transform or instruction encoder this way; the
Python API takes the object itself. Whatever goes wrong — a module that is not there, an
attribute it lacks, something that is not callable — is one :class:`ConfigError` naming the
recipe key and what is valid.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from torchrl_goalmap.errors import ConfigError


def is_import_path(text: str) -> bool:
    """Whether ``text`` has the form ``module:attribute``."""
    module, sep, attr = text.partition(":")
    return bool(sep and module and attr)


def load_object(spec: str, key: str) -> Callable:
    """The callable that ``spec`` (``module:attribute``) names; ``key`` is the recipe key that
    named it, for the error."""
    if not is_import_path(spec):
        raise ConfigError(
            f"recipe key {key!r}: {spec!r} is not an import path; valid: 'module:callable'"
        )
    module_name, _, attr = spec.partition(":")
    try:
        obj = importlib.import_module(module_name)
    except ImportError as err:
        raise ConfigError(
            f"recipe key {key!r}: module {module_name!r} cannot be imported ({err}); valid: "
            f"'module:callable' with an importable module (a module of your own: its folder on "
            f"PYTHONPATH, which the goalmap command does not extend)"
        ) from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(
                f"recipe key {key!r}: {module_name!r} has no attribute {attr!r}; valid: "
                f"'module:callable' naming a callable of that module"
            ) from None
    if not callable(obj):
        raise ConfigError(f"recipe key {key!r}: {spec!r} is a {type(obj).__name__}, not a callable")
    return obj


def import_path_of(obj: Callable) -> str | None:
    """``module:qualname`` of ``obj`` where that path loads ``obj`` back (a module-level function
    or class), else ``None`` (a lambda, a closure, an object built in a script)."""
    module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    if not module or not qualname or "<" in qualname or module == "__main__":
        return None
    spec = f"{module}:{qualname}"
    try:
        return spec if load_object(spec, "-") is obj else None
    except ConfigError:
        return None


def resolve(part: str | Callable | None, key: str) -> tuple[Callable | None, str]:
    """A user's part given as an import path or as the object: ``(callable or None, the path
    recorded for it, '' when it has none)``."""
    if part is None or part == "":
        return None, ""
    if isinstance(part, str):
        return load_object(part, key), part
    if not callable(part):
        raise ConfigError(f"{key}: {part!r} is not callable")
    return part, import_path_of(part) or ""
