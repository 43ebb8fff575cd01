"""Metrics loggers: TorchRL's CSVLogger by default, wandb (offline) when the recipe selects it."""

from __future__ import annotations

import os
import platform
from functools import cache
from pathlib import Path

from torchrl_goalmap.errors import ConfigError, GoalmapError

BACKENDS = ("csv", "wandb", "tensorboard", "none")


@cache
def cpu_model() -> str:
    """The processor's model name (``/proc/cpuinfo``), so that wall-clock figures say what ran them.

    Seconds measured on one machine do not carry over to another, even between two machines of
    one kind: compare ratios measured side by side, and record the model with every figure.
    """
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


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
    if backend == "tensorboard":
        try:
            from torchrl.record.loggers import TensorboardLogger

            return TensorboardLogger(exp_name=exp_name, log_dir=log_dir)
        except ImportError:
            raise ConfigError(
                "logger.backend=tensorboard needs TensorBoard: pip install 'torchrl_goalmap[tensorboard]'"
            ) from None
    if backend == "none":
        return _NoLogger()
    raise ConfigError(f"unknown logger.backend {backend!r}; valid: {', '.join(BACKENDS)}")


def write_video(path: str | Path, frames: list, fps: int = 25) -> None:
    """``frames`` (H x W x 3 arrays) as a video file; MP4 needs the extra 'video' (an ffmpeg
    shipped in a wheel)."""
    import imageio.v2 as imageio

    try:
        imageio.mimsave(str(path), frames, fps=fps)
    except (ValueError, ImportError, OSError) as err:
        raise GoalmapError(
            f"cannot write video {str(path)!r} ({str(err).splitlines()[0]}); for .mp4 install "
            "the 'video' extra: pip install 'torchrl_goalmap[video]'"
        ) from None


def log_video(logger, name: str, frames: list, step: int = 0) -> None:
    """The frames to a logger that takes videos (TorchRL's wandb and TensorBoard loggers)."""
    if logger is None or type(logger).__name__ not in ("WandbLogger", "TensorboardLogger"):
        return
    import numpy as np
    import torch

    video = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).unsqueeze(0)  # 1 T C H W
    logger.log_video(name, video, step=step)
