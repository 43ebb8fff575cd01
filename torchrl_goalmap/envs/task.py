"""The task floor: one description of a goal task, read once from its env and the recipe's
``env`` section, and read by every floor above instead of a task id.

A goal task is any gymnasium env whose observations are a dict of ``observation``,
``achieved_goal`` and ``desired_goal`` (gymnasium-robotics' ``GoalEnv`` convention): the Fetch
tasks, the mazes, a user's own. :func:`describe_task` makes the env once and records what the
library needs of it — the goal box the planner searches, the episode length that whole-episode
batches and evaluations are built on, the info key of its success flag, the rewards its own
``compute_reward`` gives at and away from a goal, and whether an episode ends at its goal — so
that nothing above assumes 50 steps, 3-d goals or Fetch attributes.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from torchrl_goalmap.config import EnvConfig
from torchrl_goalmap.errors import ConfigError, UnknownTaskError
from torchrl_goalmap.tasks import TASKS

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
SUCCESS_KEYS = ("is_success", "success")  # Fetch's, the mazes'


def import_gym_packages(packages) -> None:
    """Imports ``gymnasium_robotics`` and each module of ``packages`` (``env.gym_packages``), so
    that the ids they register can be made; a module that is not there is one line."""
    from torchrl_goalmap.envs.fetch import _register_fetch

    _register_fetch()
    for name in packages:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise ConfigError(
                f"recipe key 'env.gym_packages': module {name!r} cannot be imported ({err}); "
                f"valid: importable module names that register gymnasium envs (a module of "
                f"your own: its folder on PYTHONPATH, which the goalmap command does not extend)"
            ) from None


def check_task_id(task: str, packages=()) -> str:
    """``task`` if gymnasium knows it once ``packages`` are imported, else an
    :class:`UnknownTaskError` naming the nearest ids."""
    import_gym_packages(packages)
    if task not in gym.registry:
        close = difflib.get_close_matches(task, list(dict.fromkeys([*TASKS, *gym.registry])), n=3)
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        raise UnknownTaskError(
            f"recipe key 'env.task': unknown task {task!r}{hint}; valid: a registered gymnasium id with goal-dict "
            f"observations (the Fetch tasks: {', '.join(TASKS)}), registered by a module in "
            f"env.gym_packages"
        )
    return task


@dataclass
class GoalTask:
    """What the library knows of a goal task. Picklable: it travels to collector workers.

    ``factory``: a user's callable returning the gymnasium env (instead of ``gym.make(id)``).
    """

    id: str
    goal_low: torch.Tensor | None  # None: the box is not known (``box`` says which keys to set)
    goal_high: torch.Tensor | None
    goal_dim: int
    episode_steps: int
    success_key: str
    observation_dim: int
    action_dim: int
    reward_at_goal: float
    reward_away: float
    terminates_at_goal: bool
    # where an episode's end is read: "compute_terminated" (the env answers for any goal, so a
    # relabelled goal can end its transition), or "step" (it does not implement it: the
    # episodes end as its step reports, and relabelled transitions never end)
    termination: str
    has_compute_reward: bool
    success_radius: float | None = None  # None: neither the recipe nor the env says it
    gym_packages: tuple[str, ...] = ()
    kwargs: dict = field(default_factory=dict)
    factory: Callable[[], gym.Env] | None = None
    _reward_env: gym.Env | None = field(default=None, repr=False, compare=False)

    @property
    def box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(low, high)`` of the goal box the planner searches; where neither the recipe nor
        the env says it, one line naming the keys to set."""
        if self.goal_low is None:
            raise ConfigError(
                f"recipe keys 'env.goal_low', 'env.goal_high': the desired_goal space of {self.id!r} "
                f"is unbounded; set both to the {self.goal_dim}-d box its goals are drawn from"
            )
        return self.goal_low, self.goal_high

    @property
    def radius(self) -> float:
        """The goal distance within which this task counts a goal reached; where neither the
        recipe nor the env says it, one line naming the key to set."""
        if self.success_radius is None:
            raise ConfigError(
                f"recipe key 'env.success_radius': the compute_reward of {self.id!r} is not a step of "
                f"the goal distance, so its success radius is not known; set it to a positive "
                f"distance"
            )
        return self.success_radius

    @property
    def is_fetch(self) -> bool:
        return self.id in TASKS and self.factory is None

    @property
    def reward_range(self) -> tuple[float, float]:
        """``(lowest, highest)`` reward of one step: the TD target's clip is this over 1 − γ."""
        return min(self.reward_at_goal, self.reward_away), max(
            self.reward_at_goal, self.reward_away
        )

    def summary(self) -> dict:
        """What was read, JSON-ready (``goalmap task`` prints it): every field but the factory."""
        # each float32 corner as its shortest decimal (0.989, not 0.9890000224113464)
        box = {
            k: None if v is None else [float(str(np.float32(x))) for x in v.tolist()]
            for k, v in (("goal_low", self.goal_low), ("goal_high", self.goal_high))
        }
        skip = ("goal_low", "goal_high", "factory", "_reward_env", "kwargs", "gym_packages")
        fields = {k: v for k, v in self.__dict__.items() if k not in skip}
        return {**fields, **box, "gym_packages": list(self.gym_packages), "kwargs": self.kwargs}

    def make_gym(self, render_mode: str | None = None) -> gym.Env:
        """A fresh gymnasium env of this task, with its episode length."""
        if self.factory is not None:
            env = self.factory()
            if render_mode is not None and getattr(env, "render_mode", None) != render_mode:
                raise ConfigError(
                    f"env {self.id!r}: made by a factory with render_mode="
                    f"{getattr(env, 'render_mode', None)!r}; rendering needs {render_mode!r}"
                )
            return env
        import_gym_packages(self.gym_packages)
        rendering = {"render_mode": render_mode} if render_mode is not None else {}
        return gym.make(self.id, max_episode_steps=self.episode_steps, **rendering, **self.kwargs)

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """The env's own ``compute_reward`` on a batch of goals (``(n, goal_dim)`` each)."""
        if self._reward_env is None:
            self._reward_env = self.make_gym()
        reward = self._reward_env.unwrapped.compute_reward(achieved, desired, {})
        return np.asarray(reward, dtype=np.float64).reshape(achieved.shape[:-1])

    def check_compute_reward(self, n: int = 3) -> None:
        """The env's ``compute_reward`` gives one value per goal of a batch (HER rewards whole
        sampled batches in one call), or one line naming ``buffer.reward``."""
        if self._reward_env is None:
            self._reward_env = self.make_gym()
        achieved = np.zeros((n, self.goal_dim))
        desired = np.linspace(0.0, 1.0, n)[:, None] + np.zeros((n, self.goal_dim))
        reward = np.asarray(self._reward_env.unwrapped.compute_reward(achieved, desired, {}))
        if reward.size != n:
            raise ConfigError(
                f"recipe key 'buffer.reward': the compute_reward of env {self.id!r} returns shape "
                f"{tuple(reward.shape)} for a batch of {n} goals of shape ({n}, "
                f"{self.goal_dim}); valid: env with one reward per goal (compute_reward "
                f"vectorised over a leading axis, as gymnasium-robotics' are), or threshold"
            )

    def __getstate__(self):
        return {**self.__dict__, "_reward_env": None}  # workers make their own

    def check_goals(self, goals: torch.Tensor, where: str) -> None:
        """Goals of this task's dimension, or one line naming ``where`` and the dimension."""
        if goals.ndim != 2 or goals.shape[-1] != self.goal_dim:
            raise ConfigError(
                f"{where}: goals of shape {tuple(goals.shape)}; {self.id!r} has "
                f"{self.goal_dim}-d goals"
            )


def describe_task(
    env: EnvConfig | str | GoalTask, *, factory: Callable[[], gym.Env] | None = None
) -> GoalTask:
    """The :class:`GoalTask` of a recipe's ``env`` section (or a task id with every key at its
    default). Describing makes the env once, to read its spaces: a command describes its task
    once and hands the description down (everything that takes a task takes a ``GoalTask``).

    ``factory``: a user's callable returning their gymnasium env; the section's keys still set
    the box, length and success key where the env does not say them.
    """
    if isinstance(env, GoalTask):
        return env
    cfg = EnvConfig(task=env) if isinstance(env, str) else env
    return _describe(cfg, factory)


def _describe(cfg: EnvConfig, factory) -> GoalTask:
    if factory is None:
        check_task_id(cfg.task, cfg.gym_packages)
        kwargs = dict(cfg.kwargs)
        try:
            env = gym.make(
                cfg.task,
                **({"max_episode_steps": cfg.max_episode_steps} if cfg.max_episode_steps else {}),
                **kwargs,
            )
        except TypeError as err:
            raise ConfigError(
                f"recipe key 'env.kwargs': {kwargs!r} is refused by {cfg.task!r}: {err}"
            ) from None
    else:
        env = factory()
        if not isinstance(env, gym.Env):
            raise ConfigError(
                f"env factory {factory!r} returned {type(env).__name__}; valid: a gymnasium.Env"
            )
    try:
        return _read(cfg, env, factory)
    finally:
        env.close()


def _read(cfg: EnvConfig, env: gym.Env, factory) -> GoalTask:
    space = env.observation_space
    if not isinstance(space, gym.spaces.Dict) or not set(GOAL_KEYS) <= set(space.spaces):
        shown = sorted(space.spaces) if isinstance(space, gym.spaces.Dict) else type(space).__name__
        raise ConfigError(
            f"recipe key 'env.task': {cfg.task!r} observes {shown}; valid: a goal env whose "
            f"observations are a dict of {', '.join(GOAL_KEYS)}"
        )
    desired = space["desired_goal"]
    goal_dim = int(np.prod(desired.shape))
    low, high = _goal_box(cfg, env, desired, goal_dim)
    steps = cfg.max_episode_steps or (env.spec.max_episode_steps if env.spec else None)
    if not steps:
        raise ConfigError(
            f"recipe key 'env.max_episode_steps': {cfg.task!r} registers no episode length; "
            f"set env.max_episode_steps to a positive number of steps"
        )
    obs, info = env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    success_key = cfg.success_key or next((k for k in SUCCESS_KEYS if k in info), "")
    if success_key not in info:
        raise ConfigError(
            f"recipe key 'env.success_key': {cfg.success_key or '(unset)'!r} is not in "
            f"the step info of {cfg.task!r}, {sorted(info)}; valid: the info key of its success flag"
        )
    u = env.unwrapped
    goal = obs["achieved_goal"].astype(np.float64)
    far = goal + 1e3  # far outside any success radius
    has_reward = callable(getattr(u, "compute_reward", None))
    # + 0.0: Fetch's "-[d > r]" gives -0.0 at the goal, a sign no clip should inherit
    at_goal = float(np.asarray(u.compute_reward(goal, goal, {}))) + 0.0 if has_reward else 0.0
    away = float(np.asarray(u.compute_reward(far, goal, {}))) + 0.0 if has_reward else -1.0
    ends, termination = _terminates_at_goal(u, goal)
    return GoalTask(
        id=cfg.task,
        goal_low=low,
        goal_high=high,
        goal_dim=goal_dim,
        episode_steps=int(steps),
        success_key=success_key,
        observation_dim=int(np.prod(space["observation"].shape)),
        action_dim=int(np.prod(env.action_space.shape)),
        reward_at_goal=at_goal,
        reward_away=away,
        terminates_at_goal=ends,
        termination=termination,
        has_compute_reward=has_reward,
        success_radius=cfg.success_radius or _success_radius(u, goal, at_goal, away, has_reward),
        gym_packages=tuple(cfg.gym_packages),
        kwargs=dict(cfg.kwargs),
        factory=factory,
    )


def _terminates_at_goal(u, goal: np.ndarray) -> tuple[bool, str]:
    """Whether the env's episodes end at their goal, asked of its ``compute_terminated``. A
    ``GoalEnv`` that leaves it to the base class (which raises ``NotImplementedError``; gymnasium
    does not enforce the abstract method) has its termination read from ``step`` instead."""
    terminated = getattr(u, "compute_terminated", None)
    if not callable(terminated):
        return False, "step"
    try:
        return bool(terminated(goal, goal, {})), "compute_terminated"
    except NotImplementedError:
        return False, "step"


def _success_radius(u, goal: np.ndarray, at_goal: float, away: float, has_reward: bool):
    """The env's ``distance_threshold`` (Fetch's), else the goal distance at which its
    ``compute_reward`` steps from the at-goal value to the away value (a maze's radius), found by
    bisection along one direction; None where the reward is not such a step (a dense reward)."""
    threshold = getattr(u, "distance_threshold", None)
    if isinstance(threshold, (int, float)) and threshold > 0:
        return float(threshold)
    if not has_reward or at_goal == away:
        return None
    direction = np.ones_like(goal) / np.sqrt(goal.size)

    def reward(d: float) -> float:
        return float(np.asarray(u.compute_reward(goal + d * direction, goal, {}))) + 0.0

    near, far = 0.0, 1e3
    for _ in range(60):
        mid = (near + far) / 2
        near, far = (mid, far) if reward(mid) == at_goal else (near, mid)
    # a step: the at-goal value up to the radius, the away value beyond it
    probes = (near / 2, near), (far, 2 * far, 10 * far)
    if near > 0 and all(reward(d) == at_goal for d in probes[0]):
        if all(reward(d) == away for d in probes[1]):
            return round(far, 9)  # the bisection's last float digits are not the env's
    return None


def _goal_box(cfg: EnvConfig, env: gym.Env, desired, goal_dim: int):
    """The recipe's box, else the ``desired_goal`` space where finite, else the Fetch box."""
    if cfg.goal_low or cfg.goal_high:
        for key, corner in (("env.goal_low", cfg.goal_low), ("env.goal_high", cfg.goal_high)):
            if len(corner) != goal_dim:
                raise ConfigError(
                    f"recipe key {key!r}: {corner!r} has {len(corner)} values; "
                    f"{cfg.task!r} has {goal_dim}-d goals"
                )
        low, high = (torch.tensor(c, dtype=torch.float32) for c in (cfg.goal_low, cfg.goal_high))
        if not bool((low < high).all()):
            raise ConfigError(
                f"recipe keys 'env.goal_low', 'env.goal_high': {cfg.goal_low} is not below "
                f"{cfg.goal_high} in every coordinate"
            )
        return low, high
    if isinstance(desired, gym.spaces.Box) and np.isfinite(desired.low).all():
        if np.isfinite(desired.high).all():
            return (
                torch.tensor(desired.low.reshape(-1), dtype=torch.float32),
                torch.tensor(desired.high.reshape(-1), dtype=torch.float32),
            )
    u = env.unwrapped
    if hasattr(u, "initial_gripper_xpos") and hasattr(u, "target_range"):
        from torchrl_goalmap.envs.fetch import goal_box_of

        return goal_box_of(u)
    return None, None
