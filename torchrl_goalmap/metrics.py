"""Metrics loggers: TorchRL's CSVLogger by default, wandb (offline) when the recipe selects it."""
from __future__ import annotations

import os
from pathlib import Path

from torchrl_goalmap.errors import ConfigError

BACKENDS = ("csv", "wandb", "none")


class _NoLogger:
    def log_scalar(self, *args, **kwargs):
        pass


def make_logger(backend: str, run_dir: str | Path, exp_name: str, project: str = "torchrl_goalmap"):
    """A TorchRL logger writing under ``run_dir/metrics``."""
    log_dir = str(Path(run_dir) / "metrics")
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name=exp_name, log_dir=log_dir)
    if backend == "wandb":
        from torchrl.record.loggers import WandbLogger

        os.environ.setdefault("WANDB_MODE", "offline")
        return WandbLogger(exp_name=exp_name, save_dir=log_dir, project=project, offline=True)
    if backend == "none":
        return _NoLogger()
    raise ConfigError(f"unknown logger.backend {backend!r}; valid: {', '.join(BACKENDS)}")
