"""Local collection: TorchRL's ``Collector`` in this process, or ``MultiSyncCollector`` /
``MultiAsyncCollector`` over worker processes, each stepping its own env(s); ``make_collector``
hands ``collector.backend=ray`` to :mod:`torchrl_goalmap.collectors.distributed`."""

from __future__ import annotations

import contextlib
import signal
import threading
import weakref

import torch
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_goalmap.collectors.distributed import (
    is_ray_collector,
    make_ray_collector,
    shutdown_ray_collector,
)
from torchrl_goalmap.config import CollectorConfig
from torchrl_goalmap.envs import EnvFactory


def make_collector(
    envs: EnvFactory,
    seed: int,
    policy,
    cfg: CollectorConfig,
    total_frames: int,
    *,
    env=None,
):
    """One env in this process (``workers=1``), or one env in each of ``workers`` processes,
    each made by ``envs`` (the run's :class:`~torchrl_goalmap.envs.EnvFactory`, TorchRL's
    ``create_env_fn``); ``env``: the env to collect from in this process (``workers=1``,
    ``envs_per_worker=1``), made by ``envs`` when ``None``.

    Each worker steps its own env. ``collector="sync"``: a batch comes back stacked
    ``[workers, T]`` and is flattened worker by worker, so that every stored episode is
    contiguous, as HER requires (``T`` is a whole number of episodes: all Fetch v4 episodes last
    50 steps and start aligned). ``collector="async"``: the workers keep collecting while the
    learner updates, and each batch is one worker's ``[T]``, contiguous as it is.
    ``envs_per_worker = k > 1``: each worker steps ``k`` envs as one batched env; batches gain
    an env dim before ``T`` (``[workers, k, T]``), and flattening keeps each env's episodes whole.
    Worker ``i``'s envs are seeded from ``seed + 1 + i * k``.
    """
    if cfg.backend == "ray":
        return make_ray_collector(envs, seed, policy, cfg, total_frames)
    k = cfg.envs_per_worker
    if cfg.workers == 1:
        if k > 1 or env is None:  # the training env is replaced by a vector of k copies
            env = envs(seed + 1, num_envs=k)
        return Collector(
            env, policy, frames_per_batch=cfg.frames_per_batch, total_frames=total_frames
        )
    factories = envs.workers(seed + 1, cfg.workers, k)
    # the scheme TorchRL would make itself, made here so that shutdown_collector can close it
    schemes = {"policy": SharedMemWeightSyncScheme()}
    common = dict(
        frames_per_batch=cfg.frames_per_batch,
        total_frames=total_frames,
        num_threads=torch.get_num_threads(),  # the learner's share (threads.py)
        weight_sync_schemes=schemes,
    )
    with stops_held_from_workers():
        if cfg.kind == "async":
            collector = MultiAsyncCollector(factories, policy, **common)
        else:
            collector = MultiSyncCollector(factories, policy, cat_results="stack", **common)
    _SCHEMES[collector] = list(schemes.values())
    return collector


# a stop is the learner's to honour (training.policy.StopRequests), not its workers'
STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


@contextlib.contextmanager
def stops_held_from_workers():
    """Processes started inside block SIGINT and SIGTERM for their whole life (a signal mask
    survives fork and exec); the process starting them holds the two pending until the block
    ends, then handles them as it would have.

    Ctrl-C, and ``kill -- -PGID``, signal every process of the group: a worker that died of it
    left the learner to fail on a dead pipe (a traceback and no last checkpoint), or to wait on
    one for ever. With the workers deaf to both, the learner alone stops, at the end of an
    update cycle, and shuts them down with its collector (TorchRL's shutdown closes them over
    their pipes, then kills any that linger)."""
    in_main = threading.current_thread() is threading.main_thread()
    if not (in_main and hasattr(signal, "pthread_sigmask")):
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


# the weight-sync schemes made for each collector, closed with it: held here, not written onto
# TorchRL's object
_SCHEMES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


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
    for scheme in _SCHEMES.pop(collector, []):
        scheme.shutdown()
