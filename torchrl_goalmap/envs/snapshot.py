"""What the next reset and the next noise draw depend on, as tensors a checkpoint can hold.

A run resumed from a checkpoint continues as if never stopped only if every random stream and
every simulator is where the uninterrupted run had it. Three parts hold such state:

- the process: torch's, numpy's and Python's global generators (exploration noise, replay
  sampling, HER's goal draws); :func:`process_rng_state`;
- a gymnasium env: every ``numpy.random.Generator`` on its wrappers and unwrapped env (the
  task's own ``np_random``, a wrapper's draw of instructions or grasped starts), the MuJoCo
  integration state of every ``MjData`` it holds (positions, velocities, controls, mocap
  targets and the solver's warm start, which the next reset does not clear), and whatever a
  wrapper returns from its own ``resume_state()``; :func:`env_state`;
- the TorchRL env a collector steps: :class:`ResumeState` hands the state its gym env had
  *before its latest reset* (and, in a collector process, that process's generators) to
  TorchRL's ``state_dict``, so that ``collector.state_dict()`` gathers it from every worker,
  and ``collector.load_state_dict`` followed by ``collector.reset()`` replays that reset.

Everything is a tensor, and generator states travel as JSON bytes: a checkpoint still loads
with ``torch.load(weights_only=True)`` and restoring never unpickles anything.
"""

from __future__ import annotations

import json
import random

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import Transform

from torchrl_goalmap.errors import CheckpointError

__all__ = [
    "ResumableEnv",
    "ResumeState",
    "env_state",
    "load_env_state",
    "load_process_rng_state",
    "process_rng_state",
]


def _to_bytes(obj) -> torch.Tensor:
    def plain(value):
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, np.integer):
            return int(value)
        raise TypeError(f"not JSON: {type(value).__name__}")

    return torch.tensor(list(json.dumps(obj, default=plain).encode()), dtype=torch.uint8)


def _from_bytes(tensor: torch.Tensor):
    return json.loads(bytes(tensor.to(torch.uint8).tolist()).decode())


def process_rng_state() -> dict[str, torch.Tensor]:
    """This process's torch (CPU and, once initialised, CUDA), numpy and Python generators."""
    state = {
        "torch": torch.get_rng_state(),
        "numpy": _to_bytes(np.random.get_state(legacy=False)),
        "python": _to_bytes(random.getstate()),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.stack(torch.cuda.get_rng_state_all())
    return state


def load_process_rng_state(state: dict[str, torch.Tensor]) -> None:
    """Puts back what :func:`process_rng_state` took."""
    torch.set_rng_state(state["torch"])
    np_state = _from_bytes(state["numpy"])
    np_state["state"]["key"] = np.asarray(np_state["state"]["key"], dtype=np.uint32)
    np.random.set_state(np_state)
    version, internal, gauss = _from_bytes(state["python"])
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in state:
        torch.cuda.set_rng_state_all(list(state["cuda"]))


def _layers(env) -> list:
    """The env's wrappers, its unwrapped env and every env they hold (a vector env's sub-envs,
    a maze's inner MuJoCo env), each once, in a fixed order."""
    out, seen, todo = [], set(), [env]
    while todo:
        layer = todo.pop(0)
        if id(layer) in seen:
            continue
        seen.add(id(layer))
        out.append(layer)
        for _, value in sorted(vars(layer).items()):
            if isinstance(value, (gym.Env, gym.vector.VectorEnv)):
                todo.append(value)
            elif isinstance(value, (list, tuple)) and value and isinstance(value[0], gym.Env):
                todo.extend(v for v in value if isinstance(v, gym.Env))
    return out


def _is_mujoco(value, kind: str) -> bool:
    return type(value).__name__ == kind and type(value).__module__.startswith("mujoco")


def _mujoco_pairs(layer) -> list[tuple[str, object, object]]:
    """``(name, model, data)`` of each ``MjData`` a layer holds, with the layer's model."""
    attrs = sorted(vars(layer).items())
    models = [v for _, v in attrs if _is_mujoco(v, "MjModel")]
    pairs = []
    for name, value in attrs:
        if _is_mujoco(value, "MjData"):
            if len(models) != 1:
                raise CheckpointError(
                    f"{type(layer).__name__}.{name} is a MuJoCo state without one model beside "
                    f"it ({len(models)} found): it cannot be saved for an exact resume"
                )
            pairs.append((name, models[0], value))
    return pairs


def _walk(env):
    """``(key, kind, object)`` of every piece of env state, keyed by layer index and name."""
    seen: set[int] = set()
    # a wrapper that holds no state of its own (``snapshot_transparent``) takes no index: a
    # checkpoint's keys do not depend on it
    layers = [la for la in _layers(env) if not getattr(type(la), "snapshot_transparent", False)]
    for i, layer in enumerate(layers):
        for name, value in sorted(vars(layer).items()):
            if isinstance(value, np.random.Generator) and id(value) not in seen:
                seen.add(id(value))
                yield f"{i}.{type(layer).__name__}.{name}", "rng", value
        for name, model, data in _mujoco_pairs(layer):
            if id(data) not in seen:
                seen.add(id(data))
                yield f"{i}.{type(layer).__name__}.{name}", "mujoco", (model, data)
        if callable(getattr(type(layer), "resume_state", None)):
            yield f"{i}.{type(layer).__name__}", "own", layer


def env_state(env: gym.Env) -> dict[str, torch.Tensor]:
    """Every random stream and simulator state of a gymnasium env (see the module's doc)."""
    state = {}
    for key, kind, obj in _walk(env):
        if kind == "rng":
            state[f"rng/{key}"] = _to_bytes(obj.bit_generator.state)
        elif kind == "mujoco":
            import mujoco

            model, data = obj
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            buf = np.empty(mujoco.mj_stateSize(model, spec))
            mujoco.mj_getState(model, data, buf, spec)
            state[f"mujoco/{key}"] = torch.from_numpy(buf)
        else:
            for name, value in obj.resume_state().items():
                state[f"own/{key}/{name}"] = value
    return state


def load_env_state(env: gym.Env, state: dict[str, torch.Tensor]) -> None:
    """Puts back what :func:`env_state` took from an env built the same way; an env of another
    make-up (other wrappers, other simulators) is a ``CheckpointError``."""
    found = {}
    for key, kind, obj in _walk(env):
        found[key] = (kind, obj)
    wanted = {k.split("/", 2)[1] for k in state}
    if wanted != set(found):
        raise CheckpointError(
            f"the checkpoint's env state holds {sorted(wanted)}; this env has {sorted(found)}: "
            "the run's env is not the one that was saved"
        )
    for key, (kind, obj) in found.items():
        if kind == "rng":
            obj.bit_generator.state = _from_bytes(state[f"rng/{key}"])
        elif kind == "mujoco":
            import mujoco

            model, data = obj
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            saved = state[f"mujoco/{key}"].numpy()
            if saved.shape[0] != mujoco.mj_stateSize(model, spec):
                raise CheckpointError(f"the checkpoint's MuJoCo state {key} is of another model")
            mujoco.mj_setState(model, data, saved, spec)
        else:
            prefix = f"own/{key}/"
            obj.load_resume_state(
                {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
            )


class ResumableEnv(gym.Wrapper):
    """Takes the env's state just before each reset; puts a saved one back before the next.

    A collector resets an env as soon as its episode ends, so by the time a batch of whole
    episodes comes back the env has already started the next one. What that reset started from
    is kept (``before_reset``): restored into a fresh env before its first reset, the same
    episode starts again, to the bit. ``steps`` counts the steps since the last reset: 0 at a
    batch's end means no episode was in progress.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.before_reset: dict[str, torch.Tensor] | None = None
        self.pending: dict[str, torch.Tensor] | None = None
        self.steps = 0

    def reset(self, **kwargs):
        if self.pending is not None:
            load_env_state(self.env, self.pending)
            self.pending = None
        self.before_reset = env_state(self.env)
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        self.steps += 1
        return self.env.step(action)

    def state_now(self) -> dict[str, torch.Tensor]:
        """What the next reset starts from: a restored state not yet applied (an env idle since
        a resume, such as the evaluation env between two evaluations), else the env's own."""
        return dict(self.pending) if self.pending is not None else env_state(self.env)


def resumable_envs(torchrl_env) -> list[ResumableEnv]:
    """The :class:`ResumableEnv` of each gym env under a TorchRL ``GymWrapper`` (one, or a
    vector env's sub-envs), in order."""
    base = getattr(torchrl_env, "base_env", torchrl_env)
    gym_env = getattr(base, "gym_env", None)  # set by make_env
    envs = list(getattr(gym_env, "envs", [gym_env]))
    out = []
    for env in envs:
        layer = env
        while layer is not None and not isinstance(layer, ResumableEnv):
            layer = getattr(layer, "env", None)
        if layer is None:
            return []
        out.append(layer)
    return out


class ResumeState(Transform):
    """Puts an env's resume state into TorchRL's ``state_dict`` (as extra state).

    ``process_rng=True`` (an env a collector process owns alone) adds that process's generators,
    taken when the state is asked for: between two batches nothing in a collector process draws
    from them. ``mid_episode`` is 1 when an episode was in progress, where the saved reset state
    cannot replay it: such a resume is not exact, and the caller says so.
    """

    def __init__(self, process_rng: bool = False):
        super().__init__()
        self.process_rng = process_rng

    def _envs(self) -> list[ResumableEnv]:
        return resumable_envs(self.parent) if self.parent is not None else []

    def get_extra_state(self) -> dict:
        envs = self._envs()
        if not envs or any(env.before_reset is None for env in envs):
            return {}
        state: dict = {f"env{i}": env.before_reset for i, env in enumerate(envs)}
        state["mid_episode"] = torch.tensor(any(env.steps for env in envs))
        if self.process_rng:
            state["process"] = process_rng_state()
        return state

    def set_extra_state(self, state: dict) -> None:
        if not state:
            return
        envs, saved = self._envs(), sum(k.startswith("env") for k in state)
        if len(envs) != saved:
            raise CheckpointError(
                f"the checkpoint's collector state holds {saved} envs per worker; this "
                f"collector has {len(envs)} (collector.envs_per_worker)"
            )
        for i, env in enumerate(envs):
            env.pending = dict(state[f"env{i}"])
        if self.process_rng and "process" in state:
            load_process_rng_state(state["process"])
