"""What is particular to the Fetch tasks of gymnasium-robotics: their goal boxes, a faster joint
readout, one MuJoCo model shared by a worker's envs, and the grasped-start curriculum of
FetchPickAndPlace. Every goal task, Fetch included, is made by :mod:`.goal_env`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from torchrl_goalmap.tasks import EPISODE_STEPS, GRASPABLE_TASKS, TASKS, check_task  # noqa: F401 (re-exported)

# Fetch tasks sample goals up to 0.45 m above the table when the target may be in the air.
_AIR_HEIGHT = 0.45


def _register_fetch() -> None:
    """Registers gymnasium-robotics' envs. Imported here, not at module top, so env factories
    stay cheap to pickle to worker processes; its import-time notice (about Adroit envs, on
    stderr) is held back, so that a command's bad input stays one line."""
    import contextlib
    import io

    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)


class JointReadout:
    """gymnasium-robotics' ``mujoco_utils`` for one Fetch env, whose ``robot_get_obs`` reads the
    robot's joint positions and velocities by addresses looked up once per model.

    gymnasium-robotics 1.4's ``robot_get_obs`` looks every robot joint up by name, twice, at
    every step (30 ``mj_name2id`` calls and 30 small copies, a sizeable share of a step;
    ``benchmarks/throughput.py`` times a raw loop of both envs). This gives the same arrays (values, dtype, shape; ``tests/test_envs.py`` holds every
    task's observations equal) with two indexed reads. Everything else is the module's own.
    Joints other than hinges and slides (whose arrays the original could not stack either) take
    the original route.
    """

    def __init__(self, utils):
        self._utils = utils
        self._model = self._names = self._index = None

    @classmethod
    def install(cls, env: gym.Env) -> None:
        """Gives ``env``'s MuJoCo Fetch env a readout of its own (no-op for other envs)."""
        from gymnasium_robotics.utils import mujoco_utils

        u = env.unwrapped
        if getattr(u, "_utils", None) is mujoco_utils:
            u._utils = cls(mujoco_utils)

    def __getattr__(self, name):  # the rest of mujoco_utils
        if name == "_utils":  # not set yet (an object made without __init__): no recursion
            raise AttributeError(name)
        return getattr(self._utils, name)

    def robot_get_obs(self, model, data, joint_names):
        if model is not self._model or joint_names is not self._names:
            self._model, self._names, self._index = (
                model,
                joint_names,
                self._addresses(model, joint_names),
            )
        if self._index is None or data.qpos is None:
            return self._utils.robot_get_obs(model, data, joint_names)
        qpos, qvel = self._index
        return np.squeeze(data.qpos[qpos]), np.squeeze(data.qvel[qvel])

    @staticmethod
    def _addresses(model, joint_names):
        """The qpos and qvel indices of the robot's joints, in ``robot_get_obs``'s order; ``None``
        where it must take the original route."""
        import mujoco

        names = [n for n in joint_names or () if n.startswith("robot")]
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
        one_dof = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
        if not ids or any(i < 0 or model.jnt_type[i] not in one_dof for i in ids):
            return None
        return model.jnt_qposadr[ids].copy(), model.jnt_dofadr[ids].copy()


def share_mujoco_model(envs: list[gym.Env]) -> None:
    """Makes the MuJoCo envs of ``envs`` (one task, one process) step one ``MjModel``, the
    first's, each keeping its own ``MjData`` and so its own state.

    Physics only reads the model, so every env steps exactly as with its own copy; but one model
    in the cache instead of ``len(envs)`` (a Fetch model holds megabytes) makes stepping many in
    turn faster (``benchmarks/throughput.py``, ``ratio_per_core_to_raw_own_models``). Not for
    envs that render: rendering writes the target's site into
    the model and draws through a renderer bound to the env's own model.
    """
    import mujoco

    model = envs[0].unwrapped.model
    for env in envs[1:]:
        u = env.unwrapped
        if u.model.nq != model.nq or u.model.nbody != model.nbody:
            raise ValueError(f"share_mujoco_model: {env} is not the same MuJoCo model as {envs[0]}")
        data = mujoco.MjData(model)
        mujoco.mj_copyData(data, model, u.data)
        u.model, u.data = model, data
        renderer = getattr(u, "mujoco_renderer", None)
        if renderer is not None:  # it held the env's own model and data: let them go
            renderer.model, renderer.data = model, data


def goal_box_of(unwrapped) -> tuple[torch.Tensor, torch.Tensor]:
    """The box the task samples its goals from (mirrors ``FetchEnv._sample_goal``)."""
    center = np.asarray(unwrapped.initial_gripper_xpos[:3], dtype=np.float64)
    center = center + np.asarray(unwrapped.target_offset, dtype=np.float64)
    low, high = center - unwrapped.target_range, center + unwrapped.target_range
    if unwrapped.has_object:
        low[2] = high[2] = unwrapped.height_offset
        if unwrapped.target_in_the_air:
            high[2] += _AIR_HEIGHT
    return torch.tensor(low, dtype=torch.float32), torch.tensor(high, dtype=torch.float32)


class GraspedStart(gym.Wrapper):
    """A training curriculum for FetchPickAndPlace: a fraction of episodes start with the object
    already held in the closed gripper, where the task starts it on the table.

    The HER paper started half of its pick-and-place training episodes from a grasped state, so
    that lifting to goals in the air is seen long before grasping is learned. At such a reset the
    object is put between the fingers at the gripper's start position and the gripper closes for
    :attr:`SETTLE_STEPS` simulator steps (not env steps: the episode's 50 steps start after it).
    The goal is the task's own draw. Only for training: evaluation starts as the task does.
    It drives the simulation through FetchEnv's own methods (``_set_action``, ``_mujoco_step``,
    ``_step_callback``, ``_get_obs``: gymnasium-robotics 1.4's MuJoCo Fetch envs); the tests in
    ``tests/test_envs.py`` catch a version that changes them.

    Args:
        env: a FetchPickAndPlace env (an object and a gripper that is not blocked).
        probability: the chance that a reset starts grasped, in ``(0, 1]``.
    """

    SETTLE_STEPS = 5  # the fingers close on the object in 2 steps, it settles in 3 more
    _CLOSE = np.array([0.0, 0.0, 0.0, -1.0])

    def __init__(self, env: gym.Env, probability: float):
        super().__init__(env)
        unwrapped = env.unwrapped
        if not getattr(unwrapped, "has_object", False) or getattr(unwrapped, "block_gripper", True):
            raise ValueError(
                f"policy.grasped_start={probability}: {env.spec.id if env.spec else env} has no "
                f"object to grasp or a blocked gripper; only FetchPickAndPlace-v4 can start grasped "
                f"(use 0 for the other tasks)"
            )
        if not 0.0 < probability <= 1.0:
            raise ValueError(
                f"policy.grasped_start={probability}: a probability in (0, 1] (0: off)"
            )
        self.probability = probability
        self._rng = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        obs, info = self.env.reset(seed=seed, options=options)
        if self._rng.random() < self.probability:
            obs = self._grasp()
        return obs, info

    def _grasp(self) -> dict:
        u = self.env.unwrapped
        model, data, utils = u.model, u.data, u._utils
        qpos = utils.get_joint_qpos(model, data, "object0:joint").copy()
        qpos[:3] = utils.get_site_xpos(model, data, "robot0:grip")
        utils.set_joint_qpos(model, data, "object0:joint", qpos)
        utils.set_joint_qvel(model, data, "object0:joint", np.zeros(6))
        u._mujoco.mj_forward(model, data)
        for _ in range(self.SETTLE_STEPS):  # FetchEnv.step's simulation, without its time step
            u._set_action(self._CLOSE.copy())
            u._mujoco_step(self._CLOSE)
            u._step_callback()
        return u._get_obs()
