"""Local collection: TorchRL's ``Collector`` in this process, or ``MultiSyncCollector`` /
``MultiAsyncCollector`` over worker processes, each stepping its own env(s); ``make_collector``
hands ``collector.backend=ray`` to :mod:`torchrl_goalmap.collectors.distributed`."""

from __future__ import annotations

from functools import partial

import torch
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_goalmap.collectors.distributed import (
    is_ray_collector,
    make_ray_collector,
    shutdown_ray_collector,
)
from torchrl_goalmap.config import CollectorConfig
from torchrl_goalmap.envs import make_env, make_worker_env


def make_collector(
    env,
    task: str,
    seed: int,
    policy,
    cfg: CollectorConfig,
    total_frames: int,
    action_frame: str = "identity",
    grasped_start: float = 0.0,
    instructions=None,
):
    """One env in this process (``workers=1``), or one env in each of ``workers`` processes.

    Each worker steps its own env. ``collector="sync"``: a batch comes back stacked
    ``[workers, T]`` and is flattened worker by worker, so that every stored episode is
    contiguous, as HER requires (``T`` is a whole number of episodes: all Fetch v4 episodes last
    50 steps and start aligned). ``collector="async"``: the workers keep collecting while the
    learner updates, and each batch is one worker's ``[T]``, contiguous as it is.
    ``envs_per_worker = k > 1``: each worker steps ``k`` envs as one batched env; batches gain
    an env dim before ``T`` (``[workers, k, T]``), and flattening keeps each env's episodes whole.
    ``instructions``: every env in instruction mode (the end-to-end baselines).
    """
    if cfg.backend == "ray":
        return make_ray_collector(
            task,
            seed,
            policy,
            cfg,
            total_frames,
            action_frame=action_frame,
            grasped_start=grasped_start,
            instructions=instructions,
        )
    k = cfg.envs_per_worker
    if cfg.workers == 1:
        if k > 1:  # the training env is replaced by a vector of k copies
            env = make_env(
                task,
                seed=seed + 1,
                action_frame=action_frame,
                num_envs=k,
                grasped_start=grasped_start,
                share_model=cfg.share_model,
                instructions=instructions,
            )
        return Collector(
            env, policy, frames_per_batch=cfg.frames_per_batch, total_frames=total_frames
        )
    factories = [
        partial(
            make_worker_env,
            task,
            seed=seed + 1 + i * k,
            action_frame=action_frame,
            num_envs=k,
            grasped_start=grasped_start,
            share_model=cfg.share_model,
            instructions=instructions,
        )
        for i in range(cfg.workers)
    ]
    # the scheme TorchRL would make itself, made here so that shutdown_collector can close it
    schemes = {"policy": SharedMemWeightSyncScheme()}
    common = dict(
        frames_per_batch=cfg.frames_per_batch,
        total_frames=total_frames,
        num_threads=torch.get_num_threads(),  # the learner's share (threads.py)
        weight_sync_schemes=schemes,
    )
    if cfg.kind == "async":
        collector = MultiAsyncCollector(factories, policy, **common)
    else:
        collector = MultiSyncCollector(factories, policy, cat_results="stack", **common)
    collector.goalmap_weight_schemes = list(schemes.values())
    return collector


def busy_cores(cfg: CollectorConfig) -> int:
    """The cores collection keeps busy while the learner updates: an async collector's workers
    keep stepping; a sync collector's wait, so the update may use their cores."""
    return cfg.workers if cfg.kind == "async" and cfg.workers > 1 else 0


def ships_weights(cfg: CollectorConfig) -> bool:
    """Whether the collection policy lives in other processes, so that the learner must push its
    weights after each update cycle (in this process the collector shares the learner's)."""
    return cfg.backend == "ray" or cfg.workers > 1


def shutdown_collector(collector) -> None:
    """``collector.shutdown()``, then its weight-sync schemes' own shutdown.

    torchrl 0.14.1's ``MultiSyncCollector.shutdown`` leaves its ``SharedMemWeightSyncScheme``
    open; the scheme's ``__del__`` then shuts it down whenever the garbage collector runs, and
    starting a queue thread from there can deadlock the process (seen in the test suite).
    """
    if is_ray_collector(collector):
        shutdown_ray_collector(collector)
        return
    collector.shutdown()
    for scheme in getattr(collector, "goalmap_weight_schemes", []):
        scheme.shutdown()
