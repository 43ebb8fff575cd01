"""Resume of a policy run as one part: what its checkpoint holds, so that a resumed run is the
run never stopped, saved by :meth:`RunParts.save` and put back by :meth:`RunParts.restore` into the parts
built afresh (:class:`~.checkpointer.RunCheckpoint` stores them).

The training loop checkpoints between two update cycles, where the collector has handed over
a batch of whole episodes and its workers wait. At that moment the next env step and the next
update depend on: the updater (networks, targets, optimisers), the normaliser, the replay
buffer, each collector env's state before its latest reset and each collector process's
generators (``collector.state_dict()``, through :class:`~..envs.snapshot.ResumeState`), the
evaluation env's state, this process's generators (exploration noise in a one-process
collector, replay sampling, HER's goal draws), and how far each metrics file has been written.

What cannot be put back to the bit is named, once, in the resume message (:func:`limits`):
asynchronous or Ray collection (what a worker collects depends on timing), an episode in
progress at the checkpoint (a task whose episodes end at their goal splits them across
batches), and a logger other than CSV (its files cannot be rewound to the checkpoint).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from torchrl_goalmap.collectors.local import ships_weights
from torchrl_goalmap.config import CollectorConfig
from torchrl_goalmap.data.buffer_io import BufferPart
from torchrl_goalmap.envs.snapshot import resumable_envs
from torchrl_goalmap.training.checkpointer import (
    RNG,
    RunCheckpoint,
    StatePart,
    check_same_seed,
    rng_part,
)

METRICS_DIR = "metrics"


def collection_limits(cfg: CollectorConfig) -> list[str]:
    """Why this collection cannot resume to the bit (empty: it can)."""
    if cfg.backend == "ray":
        return ["collector.backend=ray (remote collectors keep no state a checkpoint reads)"]
    if cfg.kind == "async" and cfg.workers > 1:
        return ["collector.kind=async (what a worker collects depends on timing)"]
    return []


def limits(cfg: CollectorConfig, logger_backend: str | None) -> list[str]:
    """Why a resume of a run of this collection and logger cannot be exact (empty: it is)."""
    reasons = collection_limits(cfg)
    if logger_backend not in ("csv", "none"):
        reasons.append(
            f"logger.backend={logger_backend or 'a logger of your own'} (its files cannot be "
            "rewound: rows logged after the checkpoint are logged again)"
        )
    return reasons


def collector_state(collector, cfg: CollectorConfig) -> tuple[dict | None, str | None]:
    """The collector's ``state_dict`` where it can be resumed to the bit, else ``(None, why)``."""
    if collector is None or collection_limits(cfg):
        return None, None
    try:
        state = collector.state_dict()
    except (RuntimeError, OSError, EOFError) as err:  # workers already gone (a Ctrl-C)
        return None, f"the collector's workers had stopped ({type(err).__name__})"
    workers = [state[k] for k in state if str(k).startswith("worker")] or [state]
    for worker in workers:
        for value in worker.get("env_state_dict", {}).values():
            if isinstance(value, dict) and bool(value.get("mid_episode", False)):
                return None, "an episode was in progress at the checkpoint"
    return state, None


def metrics_lengths(run_dir: Path) -> dict[str, int]:
    """The byte length of every CSV metrics file under ``run_dir``."""
    root = Path(run_dir) / METRICS_DIR
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): p.stat().st_size for p in sorted(root.rglob("*.csv"))}


def rewind_metrics(run_dir: Path, lengths: dict[str, int]) -> None:
    """Cuts every CSV metrics file back to its length at the checkpoint; removes those begun
    after it, so that no row is written twice."""
    root = Path(run_dir) / METRICS_DIR
    if not root.exists():
        return
    for path in root.rglob("*.csv"):
        size = lengths.get(str(path.relative_to(root)))
        if size is None:
            path.unlink()
        elif path.stat().st_size > size:
            with open(path, "r+b") as f:
                f.truncate(size)


def start_state(checkpoints: RunCheckpoint | None, seed: int, first_eval: int) -> dict:
    """Where the loop starts: fresh (no ``checkpoints``, or none saved yet), or the latest
    checkpoint's progress, whose ``resumed_from`` names it (a checkpoint of another seed is
    refused). The parts are filled later, once built (:meth:`RunParts.restore`)."""
    state = {"env_steps": 0, "train_s": 0.0, "next_eval": first_eval, "evals": []}
    progress = checkpoints.progress() if checkpoints is not None else None
    if progress is None:
        if checkpoints is not None:
            print(
                f"goalmap: no checkpoint in {str(checkpoints.directory.parent)!r} yet; training "
                "starts from 0 env steps",
                file=sys.stderr,
            )
        return state
    found = checkpoints.latest()
    check_same_seed(progress.get("seed"), seed, found)
    return {**progress, "resumed_from": str(found)}


@dataclass
class RunParts:
    """The parts of a policy run its checkpoint holds, beside the collector (built later, from
    the checkpoint's progress): saved by :meth:`save`, filled by :meth:`restore`."""

    updater: object
    normalizer: object
    buffer: object
    eval_env: object
    collector_cfg: CollectorConfig

    def _named(self, collector: StatePart) -> dict:
        """By name, as the checkpoint holds them (the generators restored last)."""
        evaluation = resumable_envs(self.eval_env)[0]
        return {
            "updater": self.updater,
            "normalizer": self.normalizer,
            "buffer": BufferPart(self.buffer),
            "collector": collector,
            # applied at the evaluation env's next reset
            "eval_env": StatePart(
                evaluation.state_now, lambda s: setattr(evaluation, "pending", s)
            ),
            RNG: rng_part(),
        }

    def save(self, checkpoints: RunCheckpoint, progress: dict, collector) -> None:
        """The run's checkpoint at ``progress["env_steps"]``: its parts, and ``progress`` with
        whether the collector's state could be saved (an exact resume) and the metrics files'
        lengths."""
        state, why = collector_state(collector, self.collector_cfg)
        parts = self._named(StatePart(lambda: state or {}, None))
        progress = {
            **progress,
            "collector_saved": state is not None,
            "inexact": why,
            "metrics": metrics_lengths(checkpoints.directory.parent),
        }
        checkpoints.save(int(progress["env_steps"]), parts, progress)

    def restore(self, checkpoints: RunCheckpoint, state: dict, collector, sync) -> None:
        """Fills the parts built for a resumed run (``state``: :func:`start_state`'s) from its
        checkpoint: updater, normaliser, buffer, the collector's envs and generators, the
        evaluation env's state, the metrics files cut back to the checkpoint, and this
        process's generators last; then ``sync(env_steps)`` refreshes the collection policy,
        whose weights reach the collector's workers before they collect again."""

        def put_collector(saved: dict) -> None:
            if collector is not None and saved:
                collector.load_state_dict(saved)
                collector.reset()  # replays its envs' pending resets

        checkpoints.restore(self._named(StatePart(dict, put_collector)))
        if "metrics" in state:
            rewind_metrics(checkpoints.directory.parent, state["metrics"])
        policy = sync(state["env_steps"])
        if collector is not None and ships_weights(self.collector_cfg):
            collector.update_policy_weights_(policy)
