"""A user's own networks, named in recipes by import path (``user_parts:actor``)."""

import torch
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform
from torchrl.record.loggers import Logger


def actor(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    """(observation, goal) normalised and concatenated -> actions in [-1, 1]."""
    return nn.Sequential(
        nn.Linear(obs_dim + goal_dim, 24), nn.ELU(), nn.Linear(24, action_dim), nn.Tanh()
    )


def critic(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    """(observation, goal, action) -> Q of shape (n, 1)."""
    return nn.Sequential(nn.Linear(obs_dim + goal_dim + action_dim, 24), nn.ELU(), nn.Linear(24, 1))


def not_a_module(obs_dim: int, goal_dim: int, action_dim: int):
    return "a string"


def wrong_shape(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    return nn.Linear(obs_dim + goal_dim, action_dim + 1)


class PolarStep(Transform):
    """A user's action space for a Fetch arm: (rho, phi) in [-1, 1]^2, a horizontal step of
    length (rho + 1) / 2 at angle pi * phi; the policy's zero is half a step east, not "stay"."""

    def __init__(self):
        super().__init__(in_keys_inv=["action"], out_keys_inv=["action"])

    def _inv_apply_transform(self, action):
        r = (action[..., :1] + 1) / 2
        phi = torch.pi * action[..., 1:2]
        zeros = torch.zeros_like(r)
        return torch.cat([r * torch.cos(phi), r * torch.sin(phi), zeros, zeros], -1)

    def transform_action_spec(self, action_spec):
        if isinstance(action_spec, Composite):
            action_spec["action"] = self.transform_action_spec(action_spec["action"])
            return action_spec
        shape = (*action_spec.shape[:-1], 2)
        return Bounded(-1.0, 1.0, shape, dtype=action_spec.dtype, device=action_spec.device)


def polar_step() -> Transform:
    return PolarStep()


def not_a_transform():
    return 42


def needs_arguments(radius):
    return PolarStep()


class LeafSpecStep(PolarStep):
    """A transform written for a leaf action spec: TorchRL hands it the whole Composite."""

    def transform_action_spec(self, action_spec):
        return Bounded(-1.0, 1.0, (*action_spec["missing"].shape[:-1], 2))


def leaf_spec_step() -> Transform:
    return LeafSpecStep()


SEEN: list = []  # every instruction the encoder below was handed, as typed


def letters(instructions: list) -> torch.Tensor:
    """A user's instruction encoder: letter counts of each string, (batch, 26)."""
    SEEN.extend(instructions)
    out = torch.zeros(len(instructions), 26)
    for row, text in enumerate(instructions):
        for ch in str(text).lower():
            if "a" <= ch <= "z":
                out[row, ord(ch) - ord("a")] += 1.0
    return out


def not_an_encoder(instructions: list):
    return [0.0] * len(instructions)


class ListLogger(Logger):
    """A user's TorchRL logger: every scalar and video it is given, kept in :data:`LOGGED`."""

    def __init__(self, exp_name: str, log_dir: str):
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        return None

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        LOGGED.append((self.exp_name, name, float(value), step))

    def log_video(self, name: str, video, step: int | None = None, **kwargs) -> None:
        LOGGED.append((self.exp_name, name, tuple(video.shape), step))

    def log_hparams(self, cfg) -> None:
        pass

    def log_histogram(self, name: str, data, **kwargs) -> None:
        pass

    def __repr__(self) -> str:
        return f"ListLogger({self.exp_name!r})"


LOGGED: list = []


def not_a_logger(exp_name: str, log_dir: str):
    return object()


def raising_logger(exp_name: str, log_dir: str):
    raise RuntimeError("no tracking server at localhost:5000")


class _NanAfter(nn.Module):
    """An actor that works, then returns NaN from its ``calls``-th forward on: a user's network
    that diverges mid-run."""

    def __init__(self, in_dim: int, action_dim: int, calls: int):
        super().__init__()
        self.net, self.calls, self.seen = nn.Linear(in_dim, action_dim), calls, 0

    def forward(self, x):
        self.seen += 1
        out = torch.tanh(self.net(x))
        return out * float("nan") if self.seen > self.calls else out


def nan_after_100_calls(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    return _NanAfter(obs_dim + goal_dim, action_dim, 100)
