"""A user's own goal task, written as a user would: a numpy GoalEnv registered on import, named
by a recipe's ``env.gym_packages``. A point moves in a box of ``dim`` dimensions; its success
flag is written under a key of the user's choosing as a Python float, and its
``compute_reward`` pays sentinel values (``AT_GOAL``, ``AWAY``) that no other reward pays, so
that a test can tell the env's reward from any other."""

import gymnasium as gym
import numpy as np

AT_GOAL, AWAY = 7.0, 3.0
RADIUS = 0.1


class PointGoalEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, dim: int = 2, success_key: str = "success", render_mode=None):
        self.dim, self.success_key, self.render_mode = dim, success_key, render_mode
        box = gym.spaces.Box(-1.0, 1.0, (dim,), np.float64)
        self.observation_space = gym.spaces.Dict(
            {
                "observation": gym.spaces.Box(-np.inf, np.inf, (2 * dim,), np.float64),
                "achieved_goal": box,
                "desired_goal": box,
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (dim,), np.float32)
        self.position = np.zeros(dim)
        self.velocity = np.zeros(dim)
        self.goal = np.zeros(dim)

    def _obs(self):
        return {
            "observation": np.concatenate([self.position, self.velocity]),
            "achieved_goal": self.position.copy(),
            "desired_goal": self.goal.copy(),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-0.8, 0.8, self.dim)
        self.velocity = np.zeros(self.dim)
        self.goal = self.np_random.uniform(-0.8, 0.8, self.dim)
        return self._obs(), {self.success_key: 0.0}  # a Python float at reset too

    def step(self, action):
        self.velocity = 0.1 * np.clip(np.asarray(action, dtype=np.float64), -1, 1)
        self.position = np.clip(self.position + self.velocity, -1.0, 1.0)
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], self.goal, {}))
        success = float(np.linalg.norm(self.position - self.goal) <= RADIUS)  # a Python float
        return obs, reward, False, False, {self.success_key: success}

    def compute_reward(self, achieved_goal, desired_goal, info):
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return np.where(d <= RADIUS, AT_GOAL, AWAY)

    def render(self):
        frame = np.zeros((32, 32, 3), dtype=np.uint8)
        x, y = ((self.position[:2] + 1) * 15.5).astype(int)
        frame[y, x] = 255
        return frame


gym.register("UserPoint2d-v0", entry_point=PointGoalEnv, max_episode_steps=20, kwargs={"dim": 2})
gym.register(
    "UserPoint3d-v0",
    entry_point=PointGoalEnv,
    max_episode_steps=30,
    kwargs={"dim": 3, "success_key": "is_success"},
)
