"""What a run leaves behind: result files that say where they come from, metrics loggers
(TorchRL's CSVLogger by default; wandb offline, TensorBoard or a user's TorchRL logger when the recipe
selects one), videos.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from functools import cache
from pathlib import Path

from torchrl_goalmap.errors import ConfigError, GoalmapError, first_line
from torchrl_goalmap.imports import is_import_path, load_object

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


def commit(cwd: str | Path | None = None) -> str:
    """The short commit of ``cwd``'s git checkout (default: this package's), ``-dirty`` when a
    tracked file differs from it; ``unknown`` outside a checkout (an installed wheel). Files
    under ``benchmarks/results/`` do not count: benchmarks rewrite them as they run, and they are
    not the code measured."""
    cwd = Path(__file__).parent if cwd is None else Path(cwd)
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=cwd,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ":(top)",
                ":(top,exclude)benchmarks/results",
            ],
            capture_output=True,
            text=True,
            cwd=cwd,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> dict:
    """The machine a figure was measured on."""
    import torch

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def write_result(path: str | Path, payload: dict, meta: dict | None = None) -> Path:
    """``payload`` as a JSON file, led by the commit (``-dirty`` when the checkout differs from
    it), the library's version and the machine: every result file — the CLI's summaries and
    the benchmarks' results — is written here, so each says what made it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    record = dict(meta) if meta is not None else provenance()  # meta: provenance() already taken
    # a payload read back from an earlier write carries that write's provenance: this one's wins
    record.update((k, v) for k, v in payload.items() if k not in record)
    tmp = path.with_name(path.name + ".tmp")  # a stop mid-write leaves the last whole file
    tmp.write_text(json.dumps(record, indent=2))
    tmp.replace(path)
    return path


def provenance() -> dict:
    """What leads every result file: commit, library version, machine."""
    return {"commit": commit(), "library": library_version(), "machine": machine()}


def library_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("torchrl-goalmap")
    except PackageNotFoundError:
        return "unknown"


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
    if is_import_path(backend):
        return _user_logger(backend, exp_name, log_dir)
    raise ConfigError(
        f"unknown logger.backend {backend!r}; valid: {', '.join(BACKENDS)} or 'module:callable'"
    )


def _user_logger(spec: str, exp_name: str, log_dir: str):
    """A user's logger: ``spec`` called as ``factory(exp_name=..., log_dir=...)`` and returning a
    TorchRL ``Logger`` (MLflow's, or one's own subclass); anything with ``log_scalar`` is taken."""
    factory = load_object(spec, "logger.backend")
    try:
        logger = factory(exp_name=exp_name, log_dir=log_dir)
    except Exception as err:  # noqa: BLE001 - a user's logger: any failure is this one line
        raise ConfigError(
            f"recipe key 'logger.backend': {spec}(exp_name={exp_name!r}, log_dir=...) raised "
            f"{type(err).__name__}: {first_line(err)}"
        ) from None
    if not callable(getattr(logger, "log_scalar", None)):
        raise ConfigError(
            f"recipe key 'logger.backend': {spec!r} returned {type(logger).__name__}; valid: a "
            f"callable of (exp_name, log_dir) returning a TorchRL Logger (log_scalar(name, "
            f"value, step))"
        )
    return logger


# what a video file's suffix needs: imageio writes these through ffmpeg (the 'video' extra),
# .gif through Pillow (installed with matplotlib)
VIDEO_SUFFIXES = {".mp4": "ffmpeg", ".mkv": "ffmpeg", ".avi": "ffmpeg", ".mov": "ffmpeg",
                  ".webm": "ffmpeg", ".gif": "pillow"}  # fmt: skip


def check_video_path(path: str | Path) -> None:
    """Refuses, in one line and before any episode runs, a video file that could not be
    written: an unknown suffix, a folder that does not exist, an mp4 without ffmpeg."""
    path = Path(path)
    need = VIDEO_SUFFIXES.get(path.suffix.lower())
    if need is None:
        raise ConfigError(
            f"--video {str(path)!r}: unknown video format {path.suffix or '(no suffix)'!r}; "
            f"valid: {', '.join(VIDEO_SUFFIXES)}"
        )
    if path.is_dir() or not path.parent.is_dir():
        where = "is a folder" if path.is_dir() else f"folder {str(path.parent)!r} does not exist"
        raise ConfigError(f"--video {str(path)!r}: {where}")
    if need == "ffmpeg":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ConfigError(
                f"--video {str(path)!r}: {path.suffix} needs ffmpeg: pip install "
                "'torchrl_goalmap[video]' (or write a .gif)"
            ) from None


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
    """The frames to a logger that takes videos: a TorchRL ``Logger`` other than the CSV one
    (wandb's, TensorBoard's, a user's)."""
    import numpy as np
    import torch
    from torchrl.record.loggers import CSVLogger, Logger

    if not isinstance(logger, Logger) or isinstance(logger, CSVLogger):
        return

    video = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).unsqueeze(0)  # 1 T C H W
    logger.log_video(name, video, step=step)
