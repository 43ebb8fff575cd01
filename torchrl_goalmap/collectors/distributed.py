"""Collection on a Ray cluster: TorchRL's ``RayCollector`` over remote collectors, the learner here.

Each of ``collector.workers`` remote collectors is a TorchRL ``Collector`` stepping
``collector.envs_per_worker`` envs as one batched env, and keeps that env across batches, so its
episodes stay contiguous for HER. ``kind: sync`` asks every remote collector for its share of a
batch and stacks them ``[workers, k, T]`` (flattened env by env, like the local multi-process
collector); ``kind: async`` yields each remote collector's ``[k, T]`` as it arrives.

The learner pushes the collection policy's weights (normaliser snapshot included) after each
update cycle through TorchRL's Ray weight-sync scheme.
"""

from __future__ import annotations

import os
import sys
import weakref

from torchrl_goalmap.config import CollectorConfig
from torchrl_goalmap.errors import ConfigError

# What a worker process needs from the learner's environment: rendering backend, thread counts,
# and where to import the package from when it is not installed on the node.
# (GOALMAP_ENV_REPORTS: where a remote env that raises writes its report, envs/guard.py.)
PASSED_ENV_VARS = (
    "MUJOCO_GL",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "PYTHONPATH",
    "WANDB_MODE",
    "GOALMAP_ENV_REPORTS",
)


def import_ray():
    """``ray``, or one line saying how to install it."""
    # Ray rewrites 127.0.0.1 to the host's address on Linux unless this is set before import;
    # a local cluster then listens on loopback only.
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "collector.backend=ray needs Ray: pip install 'torchrl-goalmap[distributed]'"
        ) from None
    return ray


def ray_init_config(cfg: CollectorConfig) -> dict:
    """``ray.init`` keywords: join ``cfg.ray_address`` (``auto``: the running cluster), or start
    a local cluster with one CPU per remote collector when it is empty."""
    extra = [n.strip() for n in cfg.ray_env_vars.split(",") if n.strip()]
    env_vars = {name: os.environ[name] for name in (*PASSED_ENV_VARS, *extra) if name in os.environ}
    # A remote collector is one process: one torch thread unless the user passed their own.
    env_vars.setdefault("OMP_NUM_THREADS", "1")
    config = {
        "address": cfg.ray_address or None,
        "runtime_env": {"env_vars": env_vars},
        "include_dashboard": False,
        "log_to_driver": False,
        "logging_level": "warning",
        "configure_logging": True,
    }
    if not cfg.ray_address:
        config["num_cpus"] = max(os.cpu_count() or 1, int(cfg.workers * cfg.ray_cpus_per_worker))
    return config


def make_ray_collector(envs, seed: int, policy, cfg: CollectorConfig, total_frames: int):
    """A ``RayCollector`` of ``cfg.workers`` remote collectors, ``cfg.envs_per_worker`` envs each,
    made by ``envs`` (the run's :class:`~torchrl_goalmap.envs.EnvFactory`).

    Remote collector ``i`` steps envs seeded ``seed + 1 + i * k`` (as the local collectors do).
    Before any actor starts, one env is built and the policy run on its reset here, so that a
    bad env or policy raises its own error rather than Ray's "worker died unexpectedly".
    """
    ray = import_ray()
    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import RayCollector

    factories = envs.workers(seed + 1, cfg.workers, cfg.envs_per_worker)
    probe = envs(seed + 1, num_envs=cfg.envs_per_worker)
    try:
        policy(probe.reset())
    finally:
        probe.close()
    init = ray_init_config(cfg)
    started = not ray.is_initialized()
    if started:
        ray.init(**init)
    collector = RayCollector(
        factories,
        policy,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=total_frames,
        collector_class=Collector,
        sync=cfg.kind == "sync",
        ray_init_config=init,
        remote_configs={
            "num_cpus": cfg.ray_cpus_per_worker,
            "memory": cfg.ray_memory_mb_per_worker * 1024**2,
        },
    )
    # Every remote collector starts from the learner's weights (and the first push, a Gloo
    # rendezvous, happens before the clock of the first batch).
    collector.update_policy_weights_(policy)
    _STARTED_RAY[collector] = started
    return collector


# each Ray collector -> whether making it started Ray here
_STARTED_RAY: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def shutdown_ray_collector(collector) -> None:
    """Stops the remote collectors, and Ray if making this collector started it (a cluster
    that was already running, a test's for example, stays up)."""
    collector.shutdown(shutdown_ray=False)
    ray = sys.modules.get("ray")
    if _STARTED_RAY.pop(collector, False) and ray is not None and ray.is_initialized():
        ray.shutdown()


def is_ray_collector(collector) -> bool:
    """Whether ``collector`` is TorchRL's ``RayCollector`` (without importing Ray's side of
    TorchRL when no Ray collector was ever made)."""
    module = sys.modules.get("torchrl.collectors.distributed")
    return module is not None and isinstance(collector, module.RayCollector)
