"""User goal envs written the ways users write them, for the failure tests.

* ``UserGoalEnv40-v0``: a gymnasium-robotics ``GoalEnv`` subclass that implements only
  ``compute_reward`` (as Stable-Baselines3's HER asks), with 40-step episodes.
* ``UserRaising-v0``: the same env, whose ``step`` raises once the file named by
  ``USER_ENV_FAIL_FILE`` exists and the env has stepped ``FAIL_AFTER`` times — the user's bug,
  fixed by removing the file.
* ``UserScalarReward-v0``: its ``compute_reward`` returns one value for a whole batch.
"""

import os

import gymnasium as gym
import numpy as np
from gymnasium_robotics.core import GoalEnv

RADIUS = 0.1
FAIL_AFTER = 250


class PointGoal(GoalEnv):
    def __init__(self):
        box = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.observation_space = gym.spaces.Dict(
            {
                "observation": gym.spaces.Box(-np.inf, np.inf, (4,), np.float64),
                "achieved_goal": box,
                "desired_goal": box,
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.position, self.velocity, self.goal = np.zeros(2), np.zeros(2), np.zeros(2)

    def _obs(self):
        return {
            "observation": np.concatenate([self.position, self.velocity]),
            "achieved_goal": self.position.copy(),
            "desired_goal": self.goal.copy(),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-0.8, 0.8, 2)
        self.velocity = np.zeros(2)
        self.goal = self.np_random.uniform(-0.8, 0.8, 2)
        return self._obs(), {"is_success": 0.0}

    def step(self, action):
        self.velocity = 0.1 * np.clip(np.asarray(action, dtype=np.float64), -1, 1)
        self.position = np.clip(self.position + self.velocity, -1.0, 1.0)
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], self.goal, {}))
        success = float(np.linalg.norm(self.position - self.goal) <= RADIUS)
        return obs, reward, False, False, {"is_success": success}

    def compute_reward(self, achieved_goal, desired_goal, info):
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return -(d > RADIUS).astype(np.float64)


class RaisingPointGoal(PointGoal):
    steps = 0

    def step(self, action):
        self.steps += 1
        flag = os.environ.get("USER_ENV_FAIL_FILE", "")
        if flag and os.path.exists(flag) and self.steps > FAIL_AFTER:
            self.read_sensor()
        return super().step(action)

    def read_sensor(self):
        raise RuntimeError("sensor 3 returned no reading")


class ScalarRewardPointGoal(PointGoal):
    def compute_reward(self, achieved_goal, desired_goal, info):
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal))
        return -float(d > RADIUS)  # one number, whatever the batch


gym.register("UserGoalEnv40-v0", entry_point=PointGoal, max_episode_steps=40)
gym.register("UserRaising-v0", entry_point=RaisingPointGoal, max_episode_steps=40)
gym.register("UserScalarReward-v0", entry_point=ScalarRewardPointGoal, max_episode_steps=40)
