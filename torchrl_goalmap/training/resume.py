"""What a checkpoint holds beyond weights, so that a resumed run is the run never stopped.

The training loop checkpoints between two update cycles, where the collector has handed over
a batch of whole episodes and its workers wait. At that moment the next env step and the next
update depend on: each collector env's state before its latest reset and each collector
process's generators (``collector.state_dict()``, through :class:`~..envs.snapshot.ResumeState`),
the evaluation env's state, this process's generators (exploration noise in a one-process
collector, replay sampling, HER's goal draws), and how far each metrics file has been written.
:func:`take_resume_state` gathers them; :func:`restore_resume_state` puts them back once the parts are rebuilt.

What cannot be put back to the bit is named, once, in the resume message (:func:`limits`):
asynchronous or Ray collection (what a worker collects depends on timing), an episode in
progress at the checkpoint (a task whose episodes end at their goal splits them across
batches), and a logger other than CSV (its files cannot be rewound to the checkpoint).
"""

from __future__ import annotations

from pathlib import Path

from torchrl_goalmap.config import CollectorConfig
from torchrl_goalmap.envs.snapshot import (
    load_process_rng_state,
    process_rng_state,
    resumable_envs,
)
from torchrl_goalmap.errors import ConfigError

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


def check_same_seed(saved: int | None, seed: int, found: Path) -> None:
    """A resumed run keeps the seed it was started with: its streams come from the checkpoint,
    and a new ``seed`` would only make the run directory's recipe misstate how it was made."""
    if saved is not None and saved != seed:
        raise ConfigError(
            f"recipe key 'seed': {seed} on --resume of {str(found)!r}, a run started with seed "
            f"{saved}; valid: {saved} (or a new --out for another seed)"
        )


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


def take_resume_state(collector, cfg: CollectorConfig, eval_env, run_dir: Path) -> dict:
    """Everything :func:`restore_resume_state` needs, as tensors and plain values."""
    state, why = collector_state(collector, cfg)
    return {
        "collector": state,
        "inexact": why,
        "eval_env": resumable_envs(eval_env)[0].state_now(),
        "process_rng": process_rng_state(),
        "metrics": metrics_lengths(run_dir),
    }


def restore_collector(collector, state: dict) -> bool:
    """Puts a saved collector state back and replays its envs' pending resets; ``False`` when
    the checkpoint holds none (the collector then starts fresh episodes)."""
    saved = state.get("collector")
    if collector is None or not saved:
        return False
    collector.load_state_dict(saved)
    collector.reset()
    return True


def restore_resume_state(eval_env, state: dict) -> None:
    """The evaluation env's state (applied at its next reset) and this process's generators:
    the last step before the loop goes on, once every part is rebuilt."""
    if state.get("eval_env"):
        resumable_envs(eval_env)[0].pending = dict(state["eval_env"])
    if state.get("process_rng"):
        load_process_rng_state(state["process_rng"])
