"""TensorDict modules: actor, critic, normaliser, exploration, the distance head, the CEM goal
planner, the English encoder, and the pipelines that chain them."""

from torchrl_goalmap.modules.actor import GoalConditionedActor
from torchrl_goalmap.modules.agent import GoalAgent, load_policy, make_agent, save_policy
from torchrl_goalmap.modules.critic import GoalConditionedCritic
from torchrl_goalmap.modules.distance_head import (
    DistanceHead,
    load_distance_head,
    save_distance_head,
)
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.modules.normalizer import GoalObsNormalizer, NormalizerSnapshot
from torchrl_goalmap.modules.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.modules.planner import CEMGoalPlanner, calibrate_refusal, make_planner

__all__ = [
    "CEMGoalPlanner",
    "DistanceHead",
    "GaussianEpsilonNoise",
    "GoalAgent",
    "GoalConditionedActor",
    "GoalConditionedCritic",
    "GoalObsNormalizer",
    "NormalizerSnapshot",
    "calibrate_refusal",
    "instruction_pipeline",
    "load_distance_head",
    "load_policy",
    "make_agent",
    "make_planner",
    "oracle_pipeline",
    "save_distance_head",
    "save_policy",
]
