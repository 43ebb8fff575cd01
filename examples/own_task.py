"""Your own goal task, end to end: a GoalEnv of your own, its recipe, stage 2 (with your own
actor network), stage 1 on a few named places, and one instruction followed.

    python examples/own_task.py [--steps 6000] [--out runs/own_task]

The env is any gymnasium env whose observations are a dict of observation, achieved_goal and
desired_goal. The library reads from it what it needs: the goal box (here its finite
desired_goal space), the episode length (its max_episode_steps), the success key (here
"success") and its own compute_reward for hindsight relabelling.
"""

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
from torch import nn

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import describe_task, make_env
from torchrl_goalmap.modules import instruction_pipeline, load_policy
from torchrl_goalmap.workflows.common import calibrated_threshold, fit_distance_head, recipe_planner
from torchrl_goalmap.workflows.train import load_instructions, train_policy


class PointReach(gym.Env):
    """A point in the unit square, moved by a velocity command; reach the goal within 5 cm."""

    def __init__(self):
        box = gym.spaces.Box(0.0, 1.0, (2,), np.float64)
        self.observation_space = gym.spaces.Dict(
            {"observation": box, "achieved_goal": box, "desired_goal": box}
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.goal = self.np_random.uniform(0.1, 0.9, (2, 2))
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.08 * np.clip(action, -1, 1), 0.0, 1.0)
        reward = float(self.compute_reward(self.pos, self.goal, {}))
        return self._obs(), reward, False, False, {"success": float(reward == 0.0)}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0.05).astype(np.float64)

    def _obs(self):
        return {
            "observation": self.pos.copy(),
            "achieved_goal": self.pos.copy(),
            "desired_goal": self.goal.copy(),
        }


gym.register("PointReach-v0", entry_point=PointReach, max_episode_steps=25)


def small_actor(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    """Your own actor: normalised (observation, goal) in, actions in [-1, 1] out."""
    return nn.Sequential(
        nn.Linear(obs_dim + goal_dim, 64), nn.ReLU(), nn.Linear(64, action_dim), nn.Tanh()
    )


PLACES = {
    "bottom left": [0.2, 0.2],
    "top left": [0.2, 0.8],
    "top right": [0.8, 0.8],
    "centre": [0.5, 0.5],
}


def main(steps: int = 6000, out: Path = Path("runs/own_task")) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    demos = out / "places.jsonl"  # your instruction set: (instruction, demonstrated goal) lines
    demos.write_text(
        "".join(json.dumps({"instruction": k, "goal": g}) + "\n" for k, g in PLACES.items())
    )
    recipe = load_recipe(
        None,
        [
            "env.task=PointReach-v0",
            f"collector.total_frames={steps}",
            "collector.frames_per_batch=100",  # whole 25-step episodes
            "evaluation.every_frames=1000",
            "evaluation.goal_pairs_episodes=100",
            "planner.refusal_floor=0.1",
            f"instructions.demonstrations={demos}",
            "logger.backend=none",
        ],
    )
    task = describe_task(recipe.env)
    print(f"{task.id}: {task.goal_dim}-d goals in {task.box}, {task.episode_steps}-step episodes")

    # stage 2: goal -> action, with your actor (a Python object here; a recipe names one by
    # import path, policy.actor=module:callable)
    result = train_policy(recipe, out, actor=small_actor, progress=False)
    print("stage 2 success on true goals:", result.evals[-1]["success_rate"])

    # stage 1: instruction -> goal, from the places and the policy's own (asked, reached) pairs
    places = load_instructions(recipe)
    head = fit_distance_head(recipe, places, out / "goal_pairs.pt").head
    planner = recipe_planner(recipe, head, calibrated_threshold(recipe, head, places))

    # follow one instruction: encoder -> planner (writes goal) -> your actor
    env = make_env(
        recipe.env, seed=1, instructions=places.subset(["top right"], [PLACES["top right"]])
    )
    actor = load_policy(out / "policy.pt", env, task.id, actor=small_actor)[0].actor
    episode = env.rollout(
        task.episode_steps, instruction_pipeline(places.make_encoder(), planner, actor)
    )
    planned = episode["goal"][0].tolist()
    reached = bool(episode["next", "is_success"][-1])
    print("planned goal", [round(v, 3) for v in planned], "success", reached)
    env.close()
    return {"planned_goal": planned, "success": reached, "stage2": result.evals[-1]["success_rate"]}


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--out", type=Path, default=Path("runs/own_task"))
    a = p.parse_args()
    main(a.steps, a.out)
