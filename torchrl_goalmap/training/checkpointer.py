"""A run's training state as one TorchRL checkpoint: every part the next step depends on, saved
together and restored together.

:class:`RunCheckpoint` keeps a rotation of one ``torchrl.checkpoint.Checkpoint`` in
``run_dir/checkpoint/`` (TorchRL's ``CheckpointRotation``). A save is staged in a directory of
its own, switched in by a rename, and only then is the previous one removed: a stop at any
moment leaves a whole checkpoint, and what a killed save left behind is cleared by the next.

Each part is a component saved by its own ``state_dict`` (TorchRL's
``StateDictCheckpointAdapter`` with torch payloads, read back with ``weights_only=True``: a run
directory handed over by someone else never runs code on ``--resume``). The loop's counters are
one JSON component, ``progress``, which :meth:`RunCheckpoint.progress` reads before any part is
built: how large the collector is depends on it. Process generators are TorchRL's
``GlobalRNGState``, restored after every other part, so that nothing restored after them draws.

Where TorchRL's checkpoint does not reach, the library adds a part of its own: the replay buffer
(TorchRL's ``dumps`` writes its writer and sampler with pickle; :class:`~..data.buffer_io`'s
state is tensors and a cursor), and :class:`StatePart` for what has a state but no
``state_dict`` (the collector's, the evaluation env's).

Policy training, the RL baseline and behaviour cloning share the format; their parts differ
(:func:`~.policy.policy_parts`, :func:`~.bc.train_bc`'s).
"""

from __future__ import annotations

import pickle
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torchrl.checkpoint import (
    Checkpoint,
    CheckpointRotation,
    GlobalRNGState,
    StateDictCheckpointAdapter,
)
from torchrl.checkpoint import CheckpointError as TorchRLCheckpointError

from torchrl_goalmap.checkpoint import MAX_CHECKPOINT_BYTES
from torchrl_goalmap.errors import CheckpointError, ConfigError, first_line
from torchrl_goalmap.run_files import BC_STATE_FILE, CHECKPOINT_DIR, TRAIN_STATE_FILE

__all__ = ["RunCheckpoint", "StatePart", "check_same_seed", "rng_part"]

PROGRESS = "progress"
RNG = "rng"
# the manifest's metadata names the library's format: a checkpoint of another is refused
FORMAT_KEY = "goalmap_format"
FORMATS = {"train": "torchrl_goalmap.train/4", "bc": "torchrl_goalmap.bc/2"}
# files of the formats before this one, refused with a line that says so
LEGACY_FILES = {"train": TRAIN_STATE_FILE, "bc": BC_STATE_FILE}


class StatePart:
    """A state without a ``state_dict`` of its own, as a checkpoint part: ``get()`` returns it
    (a dict of tensors and plain values), ``put(state)`` puts it back."""

    def __init__(self, get: Callable[[], dict], put: Callable[[dict], None]):
        self._get, self._put = get, put

    def state_dict(self) -> dict:
        return self._get()

    def load_state_dict(self, state: dict) -> None:
        self._put(state)


def rng_part() -> GlobalRNGState:
    """This process's generators (Python's, numpy's, torch's)."""
    return GlobalRNGState()


def check_same_seed(saved: int | None, seed: int, found: Path) -> None:
    """A resumed run keeps the seed it was started with: its streams come from the checkpoint,
    and a new ``seed`` would only make the run directory's recipe misstate how it was made."""
    if saved is not None and saved != seed:
        raise ConfigError(
            f"recipe key 'seed': {seed} on --resume of {str(found)!r}, a run started with seed "
            f"{saved}; valid: {saved} (or a new --out for another seed)"
        )


_ADAPTER = StateDictCheckpointAdapter(payload_format="torch")


class RunCheckpoint:
    """The checkpoints of one kind of training (``"train"``: policy training and the RL
    baseline; ``"bc"``: behaviour cloning) in ``run_dir/checkpoint/``."""

    def __init__(self, run_dir: str | Path, kind: str):
        if kind not in FORMATS:
            raise ValueError(f"kind {kind!r}; valid: {sorted(FORMATS)}")
        self.kind, self.format = kind, FORMATS[kind]
        self.directory = Path(run_dir) / CHECKPOINT_DIR
        self.rotation = CheckpointRotation(self.directory, keep_last=1, prefix=kind)

    def latest(self) -> Path | None:
        """The last whole checkpoint, or ``None``; one of an older format is refused."""
        if not self.directory.is_dir():
            return None
        found = self.rotation.latest()  # the newest whose manifest reads
        named = sorted(
            p for p in self.directory.glob(f"{self.kind}-*") if p.name.split("-", 1)[1].isdigit()
        )
        if named and named[-1] != found:  # a newer one that does not read: said, never skipped
            self._manifest(named[-1])
        legacy = self.directory / LEGACY_FILES[self.kind]
        if found is None and legacy.exists():
            raise CheckpointError(
                f"checkpoint {str(legacy)!r} is of an earlier goalmap format; valid: a "
                f"checkpoint this version wrote (train again into a new --out)"
            )
        return found

    def progress(self) -> dict | None:
        """The latest checkpoint's counters (``None`` without one), read alone: the parts are
        built, and sized, from them before :meth:`restore` fills them."""
        found = self.latest()
        if found is None:
            return None
        progress: dict = {}
        self._load(found, _checkpoint_of({}, progress), [PROGRESS])
        return progress

    def save(self, step: int, parts: Mapping[str, Any], progress: dict) -> Path:
        """Saves ``parts`` (each with ``state_dict``) and ``progress`` as the checkpoint at
        ``step``; the previous one is removed once this one is whole."""
        for leftover in self.directory.glob(f".{self.kind}-*"):  # of a save that was killed
            shutil.rmtree(leftover, ignore_errors=True)
        checkpoint = _checkpoint_of(parts, dict(progress))
        return self.rotation.save(checkpoint, step=step, metadata={FORMAT_KEY: self.format})

    def restore(self, parts: Mapping[str, Any]) -> Path:
        """Fills ``parts`` from the latest checkpoint (the generators last); its path."""
        found = self.latest()
        if found is None:
            raise CheckpointError(f"no checkpoint in {str(self.directory)!r} to resume from")
        checkpoint = _checkpoint_of(parts)
        first = [n for n in parts if n != RNG]
        self._load(found, checkpoint, first)
        if RNG in parts:
            self._load(found, checkpoint, [RNG])
        return found

    def saved(self) -> dict | None:
        """Every part's saved state as plain dicts (``None`` without a checkpoint), read
        without live parts: for tests and reports that compare checkpoints."""
        found = self.latest()
        if found is None:
            return None
        manifest = self._manifest(found)
        holders = {name: _Holder() for name in manifest["components"] if name != PROGRESS}
        progress: dict = {}
        self._load(found, _checkpoint_of(holders, progress), list(manifest["components"]))
        return {**{name: holder.state for name, holder in holders.items()}, PROGRESS: progress}

    def _manifest(self, found: Path) -> dict:
        try:
            manifest = Checkpoint.manifest(found)
        except (TorchRLCheckpointError, OSError, ValueError) as err:
            raise CheckpointError(
                f"checkpoint {str(found)!r} is unreadable ({type(err).__name__}: "
                f"{first_line(err)}); valid: a checkpoint goalmap wrote whole (a new --out "
                f"trains afresh; nothing was changed)"
            ) from None
        fmt = (manifest.get("metadata") or {}).get(FORMAT_KEY)
        if fmt != self.format:
            raise CheckpointError(
                f"checkpoint {str(found)!r} has format {fmt!r}; expected {self.format!r}"
            )
        return manifest

    def _load(self, found: Path, checkpoint: Checkpoint, names: list[str]) -> None:
        manifest = self._manifest(found)
        missing = sorted(set(names) - set(manifest["components"]))
        if missing:
            raise CheckpointError(
                f"checkpoint {str(found)!r} holds no {', '.join(missing)}; it holds "
                f"{', '.join(sorted(manifest['components']))}"
            )
        size = sum(p.stat().st_size for p in found.rglob("*") if p.is_file())
        if size > MAX_CHECKPOINT_BYTES:
            raise CheckpointError(
                f"checkpoint {str(found)!r} is {size} bytes; at most {MAX_CHECKPOINT_BYTES} "
                f"are read"
            )
        try:
            checkpoint.load(found, components=names, map_location="cpu")
        except TorchRLCheckpointError as err:
            cause = err.__cause__
            name = next(iter(err.result.incompatible), "?") if err.result else "?"
            if isinstance(cause, CheckpointError):  # a part's own check
                raise CheckpointError(f"checkpoint {str(found)!r}: {cause}") from None
            if isinstance(cause, (KeyError, RuntimeError, ValueError, TypeError)) and not (
                _is_unpickling_error(cause)
            ):
                raise CheckpointError(
                    f"checkpoint {str(found)!r}: its {name!r} does not fit this run "
                    f"({type(cause).__name__}: {first_line(cause)})"
                ) from None
            raise CheckpointError(
                f"checkpoint {str(found)!r}: its {name!r} is corrupt or not a torch file "
                f"({type(cause).__name__ if cause else 'unreadable'})"
            ) from None
        except (OSError, ValueError) as err:
            raise CheckpointError(
                f"checkpoint {str(found)!r} is corrupt ({type(err).__name__})"
            ) from None


def _checkpoint_of(parts: Mapping[str, Any], progress: dict | None = None) -> Checkpoint:
    """A TorchRL checkpoint over ``parts`` (torch payloads) and, given, the JSON progress."""
    checkpoint = Checkpoint(**({} if progress is None else {PROGRESS: progress}))
    for name, part in parts.items():
        checkpoint.register(name, part, adapter=_ADAPTER)
    return checkpoint


class _Holder:
    """A part that only receives a saved state (:meth:`RunCheckpoint.saved`)."""

    state: Any = None

    def state_dict(self):
        return self.state

    def load_state_dict(self, state):
        self.state = state


def _is_unpickling_error(err: BaseException) -> bool:
    """Whether reading a part's payload failed (not fitting what was read into the part)."""
    text = str(err)
    return (
        isinstance(err, (pickle.UnpicklingError, EOFError))
        or "weights_only" in text
        or "PytorchStreamReader" in text  # a truncated or damaged torch file
    )
