"""Build the instruction pipeline from zoo parts and follow one instruction (the README's example)."""

from torchrl_goalmap.assets import zoo_goal_pairs_path, zoo_path
from torchrl_goalmap.config import DistanceConfig
from torchrl_goalmap.data import load_demonstrations, load_goal_pairs
from torchrl_goalmap.envs import goal_box, make_env
from torchrl_goalmap.modules import CEMGoalPlanner, instruction_pipeline, load_policy
from torchrl_goalmap.training import build_tuples, train_distance_head

task = "FetchReach-v4"
demos = load_demonstrations("fetch_reach_places.jsonl")  # (instruction c, goal g*) pairs
pairs = load_goal_pairs(zoo_goal_pairs_path(task))  # the zoo policy's (asked g, reached g') pairs
low, high = goal_box(task)
tuples = build_tuples(demos, pairs, demos.make_encoder())  # stage 1: train Dist(c, g)
head = train_distance_head(tuples, low, high, DistanceConfig(steps=1500), progress=False).head
env = make_env(
    task, seed=0, instructions=demos.subset(["far left high"], [[1.4418, 0.8491, 0.6147]])
)
actor = load_policy(zoo_path(task), env, task)[0].actor  # stage 2: the zoo's goal-conditioned actor
pipeline = instruction_pipeline(demos.make_encoder(), CEMGoalPlanner(head, low, high), actor)
episode = env.rollout(50, pipeline)  # encoder -> planner (writes `goal`) -> actor
print(
    "planned goal", episode["goal"][0].tolist(), "success", bool(episode["next", "is_success"][-1])
)
