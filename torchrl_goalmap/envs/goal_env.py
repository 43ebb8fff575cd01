"""Goal tasks through TorchRL's ``GymWrapper``: float32, the desired goal exposed as ``goal``,
success read from the env's own info flag (its :class:`~.task.GoalTask` says which key) as
``is_success``.

In *instruction mode* the env is handed an instruction set (anything with ``codes`` ``(n, k)``
and ``goals`` ``(n, goal_dim)`` tensors, such as :class:`~torchrl_goalmap.data.InstructionSet`):
at each reset it draws one demonstration (c, g*), makes g* the env's real goal (so reward and
success stay the env's own), exposes c as ``instruction`` and g* as ``target_goal`` only, for
metrics. Nothing the policy reads carries g*: its ``goal`` must come from the planner.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    GymWrapper,
    InitTracker,
    RenameTransform,
    TransformedEnv,
)
from torchrl.envs.libs.gym import default_info_dict_reader

from torchrl_goalmap import keys
from torchrl_goalmap.config import EnvConfig
from torchrl_goalmap.envs.action_spaces import make_action_frame
from torchrl_goalmap.envs.fetch import GraspedStart, JointReadout, goal_box_of, share_mujoco_model
from torchrl_goalmap.envs.guard import EnvGuard, mark_worker_process
from torchrl_goalmap.envs.snapshot import ResumableEnv, ResumeState
from torchrl_goalmap.envs.task import GoalTask, describe_task
from torchrl_goalmap.errors import ConfigError, first_line
from torchrl_goalmap.seeding import seed_everything

DESIRED_GOAL = "desired_goal"

TaskLike = str | EnvConfig | GoalTask | Callable[[], gym.Env]


def as_task(task: TaskLike) -> GoalTask:
    """The :class:`GoalTask` of a task id, a recipe's ``env`` section, a description, or a
    user's callable returning a gymnasium goal env."""
    if isinstance(task, (str, EnvConfig, GoalTask)):
        return describe_task(task)
    if callable(task):
        name = getattr(task, "__qualname__", type(task).__name__)
        return describe_task(EnvConfig(task=name), factory=task)
    raise TypeError(f"a task is an id, an EnvConfig, a GoalTask or an env factory; got {task!r}")


class SuccessInfo(gym.Wrapper):
    """Writes the env's success flag (``info[success_key]``: a bool, a Python float or a numpy
    scalar; at reset and at every step) as a float32 ``info["is_success"]``, as Fetch writes it, the one key the library reads; TorchRL's info
    reader takes numpy scalars, not Python numbers."""

    def __init__(self, env: gym.Env, success_key: str):
        super().__init__(env)
        self.success_key = success_key

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info[keys.SUCCESS] = np.float32(info.get(self.success_key, 0.0))
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info[keys.SUCCESS] = np.float32(info.get(self.success_key, 0.0))
        return obs, reward, terminated, truncated, info


def _make_gym(
    task: TaskLike,
    render_mode: str | None = None,
    grasped_start: float = 0.0,
    resumable: bool = False,
) -> gym.Env:
    """gymnasium's env for ``task``, guarded (:class:`EnvGuard`); a Fetch env's robot joints
    read by address (:class:`JointReadout`); outermost, with ``resumable``, the
    :class:`ResumableEnv` a checkpoint reads."""
    task = as_task(task)
    env = task.make_gym(render_mode)
    JointReadout.install(env)  # a no-op for other envs
    env = EnvGuard(env)  # what the env raises reaches the learner as its own error
    if not task.is_fetch:  # Fetch writes is_success as a numpy float already
        env = SuccessInfo(env, task.success_key)
    if grasped_start:
        env = GraspedStart(env, grasped_start)  # < 0: its error
    return ResumableEnv(env) if resumable else env


def _make_instructed_gym(
    task: GoalTask,
    render_mode: str | None,
    grasped_start: float,
    codes: np.ndarray,
    goals: np.ndarray,
    order: str,
    resumable: bool = False,
) -> gym.Env:
    """:func:`_make_gym` in instruction mode (:class:`InstructedGoal`); picklable as a partial."""
    env = InstructedGoal(_make_gym(task, render_mode, grasped_start), codes, goals, order=order)
    return ResumableEnv(env) if resumable else env


def restart_cycle(env) -> None:
    """The next reset of a TorchRL env in instruction mode (``instruction_order="cycle"``)
    takes the first instruction again."""
    layer = env.base_env.gym_env
    while not isinstance(layer, InstructedGoal):
        layer = layer.env
    layer.restart_cycle()


def goal_box(task: TaskLike) -> tuple[torch.Tensor, torch.Tensor]:
    """``(low, high)`` of ``task``'s goal space, float32 tensors of shape ``(goal_dim,)``; read
    once per task (:func:`~.task.describe_task`), no env made per call."""
    low, high = as_task(task).box
    return low.clone(), high.clone()


class InstructedGoal(gym.Wrapper):
    """At each reset, picks a demonstration (c, g*) and makes g* the env's real goal.

    Args:
        env: a goal env whose unwrapped env reads its goal from ``goal`` (gymnasium-robotics'
            Fetch and maze envs do).
        codes: instruction codes, ``(n, k)``, exposed under ``instruction``.
        goals: demonstrated goals g*, ``(n, goal_dim)``.
        order: ``"random"`` (uniform draw, seeded by ``reset(seed=...)``) or ``"cycle"``
            (instructions in turn: balanced evaluation).
    """

    def __init__(self, env: gym.Env, codes: np.ndarray, goals: np.ndarray, order: str = "random"):
        super().__init__(env)
        if order not in ("random", "cycle"):
            raise ValueError(f"instruction order {order!r}; valid: 'random', 'cycle'")
        self._codes, self._goals, self._order = codes, goals.astype(np.float64), order
        self._rng = np.random.default_rng()
        self._next = 0
        self._code = codes[0]
        if np.issubdtype(codes.dtype, np.integer):
            space = gym.spaces.Box(0, int(codes.max()), shape=codes.shape[1:], dtype=np.int64)
        else:
            space = gym.spaces.Box(-np.inf, np.inf, shape=codes.shape[1:], dtype=np.float32)
        self.observation_space = gym.spaces.Dict(
            {**env.observation_space.spaces, keys.INSTRUCTION: space}
        )

    def restart_cycle(self) -> None:
        """The next reset takes the first instruction again (``order="cycle"``)."""
        self._next = 0

    def resume_state(self) -> dict[str, torch.Tensor]:
        """The cycle's position (its random stream is found as any generator is)."""
        return {"next": torch.tensor(self._next)}

    def load_resume_state(self, state: dict[str, torch.Tensor]) -> None:
        self._next = int(state["next"])

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        obs, info = self.env.reset(seed=seed, options=options)
        if self._order == "cycle":
            index, self._next = self._next, (self._next + 1) % len(self._goals)
        else:
            index = int(self._rng.integers(len(self._goals)))
        goal = self._goals[index]
        # The env reads self.goal for reward, success and the rendered target.
        unwrapped = self.env.unwrapped
        unwrapped.goal = goal.copy()
        show_target = getattr(unwrapped, "update_target_site_pos", None)  # the mazes' marker
        if callable(show_target):
            try:
                show_target()
            except TypeError:  # the maze base class's form takes a position
                pass
        obs[DESIRED_GOAL] = goal.copy()
        self._code = self._codes[index]
        # a copy each time: TorchRL may share an observation's memory, and a tensordict zeroed
        # in place (a collector's reset) would otherwise zero a row of the instruction table
        obs[keys.INSTRUCTION] = self._code.copy()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs[keys.INSTRUCTION] = self._code.copy()
        return obs, reward, terminated, truncated, info


def make_env(
    task: TaskLike,
    *,
    seed: int | None = None,
    instructions=None,
    instruction_order: str = "random",
    device: str = "cpu",
    render_mode: str | None = None,
    action_frame: str = "identity",
    num_envs: int = 1,
    grasped_start: float = 0.0,
    share_model: bool = True,
    own_process: bool = False,
    resumable: bool = False,
) -> TransformedEnv:
    """A goal task as TorchRL sees it.

    ``task``: a gymnasium id, a recipe's ``env`` section, a :class:`GoalTask`, or a callable
    returning a gymnasium goal env (picklable, for collector workers).

    Keys: ``observation``, ``achieved_goal``, ``is_success`` and either ``goal`` (training) or,
    with ``instructions``, ``instruction`` + ``target_goal`` (instruction mode). ``is_init``
    marks each episode's first step, where the planner replans.

    ``num_envs > 1``: that many copies stepped one after another in this
    process by gymnasium's ``SyncVectorEnv`` (batch size ``[num_envs]``), so that TorchRL's
    per-step cost and the policy's forward pass are paid once for all of them. Its autoreset is
    disabled: TorchRL resets the envs that are done, as for a single env. Sub-env ``i`` is
    seeded ``seed + i``. Unless they render or ``share_model=False``, the sub-envs of a Fetch
    task step one MuJoCo model (:func:`share_mujoco_model`).

    ``grasped_start > 0``: that fraction of episodes starts with the object held
    (:class:`GraspedStart`, FetchPickAndPlace only): a training curriculum; evaluation starts
    episodes as the task does.

    ``resumable``: the env's state goes into a checkpoint (:class:`~.snapshot.ResumableEnv`
    takes it at each reset, :class:`~.snapshot.ResumeState` hands it to TorchRL's
    ``state_dict``): the envs of a training run (:class:`EnvFactory`); ``own_process``: a
    collector process's env, whose process generators it saves too.
    """
    task = as_task(task)
    info_spec = None
    if instructions is None:
        make_one = partial(_make_gym, task, render_mode, grasped_start, resumable)
        goal_out = keys.GOAL
    else:
        task.check_goals(instructions.goals, "instruction set")
        make_one = partial(
            _make_instructed_gym,
            task,
            render_mode,
            grasped_start,
            instructions.codes.numpy(),
            instructions.goals.numpy(),
            instruction_order,
            resumable,
        )
        goal_out = keys.TARGET_GOAL
    if num_envs > 1:
        vector = gym.vector.SyncVectorEnv(
            [make_one] * num_envs, autoreset_mode=gym.vector.AutoresetMode.DISABLED
        )
        if share_model and render_mode is None and task.is_fetch:
            share_mujoco_model(vector.envs)
        gym_env = vector
        info_spec = Composite({keys.SUCCESS: Unbounded((num_envs,))}, shape=[num_envs])
    else:
        gym_env = make_one()
    base = GymWrapper(gym_env, device=device)
    base.gym_env = gym_env  # the library's own handle on what it wrapped (render, resume, goals)
    base.set_info_dict_reader(default_info_dict_reader([keys.SUCCESS], spec=info_spec))
    env = TransformedEnv(
        base,
        Compose(
            *([ResumeState(process_rng=own_process)] if resumable else []),
            DoubleToFloat(),
            RenameTransform(in_keys=[DESIRED_GOAL], out_keys=[goal_out], create_copy=False),
            InitTracker(),
        ),
    )
    frame = make_action_frame(action_frame)
    if frame is not None:
        env.append_transform(frame)
        try:
            env.action_spec  # noqa: B018 - a transform_action_spec that fails: one line, here
        except Exception as err:  # noqa: BLE001 - a user's transform may raise anything
            raise ConfigError(
                f"recipe key 'env.action_transform': the transform_action_spec of {action_frame!r} "
                f"failed ({type(err).__name__}: {first_line(err)}); "
                "valid: a Transform whose transform_action_spec takes the env's action spec "
                "(TorchRL passes the whole Composite: replace its 'action' entry) and returns it"
            ) from None
    if seed is not None:
        env.set_seed(seed)
    env.goal_task = task  # what episodes run to and evaluations read: its length, its goals
    return env


def episode_steps(env, default: int = 1000) -> int:
    """The episode length of an env made by :func:`make_env` (``default`` for another env)."""
    task = getattr(env, "goal_task", None)
    return task.episode_steps if task is not None else default


def env_goal_box(env: TransformedEnv) -> tuple[torch.Tensor, torch.Tensor]:
    """The goal box of a Fetch env made by :func:`make_env`, read off its simulator."""
    return goal_box_of(env.base_env.gym_env.unwrapped)


def make_worker_env(task: TaskLike, *, seed: int, **kwargs) -> TransformedEnv:
    """:func:`make_env` for a collector process (local or a Ray actor): first seeds that
    process's torch and numpy generators from ``seed``, so that its exploration noise is its
    own stream and the same in every run (a fresh process otherwise starts torch's default
    seed, and every worker would draw the same noise)."""
    seed_everything(seed)
    mark_worker_process()  # an env that raises here reports to the learner (guard.py)
    return make_env(task, seed=seed, own_process=True, **kwargs)


@dataclass(frozen=True)
class EnvFactory:
    """Every env of one training run, bar its seed and how many step together: the one seam
    between a method and the collectors, which take :meth:`worker` as TorchRL's
    ``create_env_fn``.

    ``task``, ``action_frame``: what every env is; ``grasped_start``: the training envs'
    curriculum (the evaluation env starts episodes as the task does); ``instructions``: every
    env in instruction mode (the end-to-end baselines); ``share_model``: the sub-envs of a
    vector step one MuJoCo model. Picklable, for collector processes.
    """

    task: TaskLike
    action_frame: str = "identity"
    grasped_start: float = 0.0
    instructions: object = None
    share_model: bool = True

    def __call__(self, seed: int | None, num_envs: int = 1) -> TransformedEnv:
        """A training env in this process."""
        return make_env(self.task, seed=seed, num_envs=num_envs, **self._kwargs())

    def worker(self, seed: int, num_envs: int = 1) -> TransformedEnv:
        """A training env for a collector process (:func:`make_worker_env`)."""
        return make_worker_env(self.task, seed=seed, num_envs=num_envs, **self._kwargs())

    def workers(self, seed: int, count: int, num_envs: int = 1) -> list:
        """``count`` collector processes' ``create_env_fn``: ``num_envs`` envs each, worker
        ``i``'s seeded from ``seed + i * num_envs``."""
        return [partial(self.worker, seed + i * num_envs, num_envs) for i in range(count)]

    def evaluation(self, seed: int | None) -> TransformedEnv:
        """The deterministic evaluation env: no curriculum, instructions in turn."""
        return make_env(
            self.task,
            seed=seed,
            action_frame=self.action_frame,
            instructions=self.instructions,
            instruction_order="cycle",
            resumable=True,
        )

    def _kwargs(self) -> dict:
        return dict(
            action_frame=self.action_frame,
            grasped_start=self.grasped_start,
            instructions=self.instructions,
            share_model=self.share_model,
            resumable=True,
        )
