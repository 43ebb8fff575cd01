"""New action spaces as TorchRL transforms: the policy acts in another Cartesian frame.

Fetch actions are ``(dx, dy, dz, gripper)`` in [-1, 1]. ``ActionFrame`` maps the policy's
displacement through a fixed matrix before the env sees it (rotated or mirrored frame, permuted
axes, another gain), clipped back to the action box; the gripper command passes unchanged.
``ReducedAction`` gives the policy fewer action dimensions — ``xyz_only`` (no gripper command)
or ``planar`` (dx, dy) — so the actor is a different module, with another output size. Only the
policy has to be retrained for either: goals, demonstrations and the distance head live in the
goal space, which does not change.
"""

from __future__ import annotations

import math

import torch
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from torchrl_goalmap import keys
from torchrl_goalmap.errors import ConfigError, first_line
from torchrl_goalmap.imports import is_import_path, load_object


def _rotation_z(deg: float) -> list[list[float]]:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]


FRAMES: dict[str, list[list[float]]] = {
    "identity": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]],
    "mirror_y": [[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]],
    "rotate_z_90": _rotation_z(90),
    "rotate_z_45": _rotation_z(45),
    "permute_xyz": [[0, 1.0, 0], [0, 0, 1.0], [1.0, 0, 0]],
    "half_gain": [[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]],
}


class ActionFrame(Transform):
    """``env_action[:3] = clip(M @ policy_action[:3])``; ``env_action[3:]`` unchanged."""

    def __init__(self, matrix, action_key=keys.ACTION):
        super().__init__(in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.register_buffer("matrix", torch.as_tensor(matrix, dtype=torch.float32))

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        xyz = action[..., :3] @ self.matrix.T
        return torch.cat([xyz.clamp(-1.0, 1.0), action[..., 3:]], -1)


class ReducedAction(Transform):
    """The policy commands only the env's action dimensions ``kept``; the others are held at 0
    (no displacement, no gripper command). The policy's action spec has ``len(kept)`` entries."""

    def __init__(self, kept: tuple[int, ...], size: int = 4, action_key=keys.ACTION):
        super().__init__(in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.kept, self.size = tuple(kept), size

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        full = action.new_zeros(*action.shape[:-1], self.size)
        full[..., list(self.kept)] = action
        return full

    def transform_action_spec(self, action_spec):
        if isinstance(action_spec, Composite):  # the full action spec: change the action's entry
            key = self.in_keys_inv[0]
            action_spec[key] = self.transform_action_spec(action_spec[key])
            return action_spec
        shape = (*action_spec.shape[:-1], len(self.kept))
        return Bounded(-1.0, 1.0, shape, dtype=action_spec.dtype, device=action_spec.device)


REDUCED: dict[str, tuple[int, ...]] = {"xyz_only": (0, 1, 2), "planar": (0, 1)}


def make_action_frame(name: str) -> Transform | None:
    """The transform of a shipped frame name (``None`` for ``identity``) or of a user's
    ``module:callable`` (``env.action_transform``), called with no arguments."""
    if is_import_path(name):
        factory = load_object(name, "env.action_transform")
        try:
            transform = factory()
        except Exception as err:  # noqa: BLE001 - a user's factory may raise anything
            raise ConfigError(
                f"recipe key 'env.action_transform': {name}() raised {type(err).__name__} "
                f"({first_line(err)}); valid: a callable taking "
                "no arguments and returning a torchrl.envs.Transform"
            ) from None
        if not isinstance(transform, Transform):
            raise ConfigError(
                f"recipe key 'env.action_transform': {name}() returned a "
                f"{type(transform).__name__}; valid: a torchrl.envs.Transform"
            )
        return transform
    if name in REDUCED:
        return ReducedAction(REDUCED[name])
    if name not in FRAMES:
        valid = ", ".join([*FRAMES, *REDUCED])
        raise ConfigError(f"unknown env.action_frame {name!r}; valid: {valid}")
    return None if name == "identity" else ActionFrame(FRAMES[name])


def hold_action(env, stay=None, samples: int = 4096) -> torch.Tensor:
    """The policy's action that holds the robot still: the action in the policy's box that the
    env's action transforms map closest to ``stay`` (default: the env's zero action, "no
    displacement, no gripper command" for Fetch).

    Zero is that action only where the policy's action space is centred on "stay"; a user's
    transform need not be (a polar action's zero is a step of half the radius). The search is
    deterministic: a fixed grid of ``samples`` random actions with the box's centre, then a
    few gradient steps from the best where the transform is differentiable.
    """
    from tensordict import TensorDict

    spec = env.action_spec
    low = torch.as_tensor(spec.space.low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(spec.space.high, dtype=torch.float32).reshape(-1)
    base = env.base_env.action_spec
    size = base.shape[-1]
    stay = torch.zeros(size) if stay is None else torch.as_tensor(stay, dtype=torch.float32)
    transforms = [t for t in env.transform if t.in_keys_inv]

    def to_env(action: torch.Tensor) -> torch.Tensor:
        td = TensorDict({keys.ACTION: action}, action.shape[:-1])
        for t in reversed(transforms):  # the inverse pass, as the env applies it to an action
            td = t.inv(td)
        return td[keys.ACTION]

    if not transforms:
        return stay.clamp(low, high)
    gen = torch.Generator().manual_seed(0)
    grid = low + (high - low) * torch.rand(samples, low.numel(), generator=gen)
    grid = torch.cat([((low + high) / 2).unsqueeze(0), grid])
    with torch.no_grad():
        best = grid[(to_env(grid) - stay).norm(dim=-1).argmin()]
    action = best.clone().requires_grad_(True)
    optim = torch.optim.Adam([action], lr=0.01)
    try:
        for _ in range(200):
            loss = (to_env(action) - stay).pow(2).sum()
            optim.zero_grad()
            loss.backward()
            optim.step()
            with torch.no_grad():
                action.clamp_(low, high)
    except RuntimeError:  # a transform that is not differentiable: the grid's best stays
        return best
    with torch.no_grad():
        refined = action.detach()
        worse = (to_env(refined) - stay).norm() > (to_env(best) - stay).norm()
    return best if bool(worse) else refined
