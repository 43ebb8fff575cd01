"""The distance head fits a synthetic mapping, and its argmin recovers the demonstrated goals."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_goalmap import keys
from torchrl_goalmap.config import DistanceConfig
from torchrl_goalmap.data.instructions import load_demonstrations
from torchrl_goalmap.modules.planner import CEMGoalPlanner
from torchrl_goalmap.training.distance import build_tuples, train_distance_head

LOW, HIGH = torch.tensor([1.1918, 0.5991, 0.3847]), torch.tensor([1.4918, 0.8991, 0.6847])


def test_tuples_follow_eq1():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    asked = LOW + (HIGH - LOW) * torch.rand(7, 3)
    reached = asked + 0.01
    tuples = build_tuples(
        iset, TensorDict({"asked_goal": asked, "reached_goal": reached}, [7]), iset.make_encoder()
    )
    assert tuples.shape == (len(iset) * 7,)
    d = (tuples["reached_goal"] - tuples[keys.TARGET_GOAL]).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(tuples["target_distance"], d)
    # g and g' differ: d is measured from where the policy got, not from where it was sent
    assert not torch.allclose(
        tuples["target_distance"],
        (tuples[keys.GOAL] - tuples[keys.TARGET_GOAL]).norm(dim=-1, keepdim=True),
    )


@pytest.mark.slow
def test_fits_a_synthetic_mapping():
    torch.manual_seed(0)
    iset = load_demonstrations("fetch_reach_places.jsonl")
    # A biased policy: it always lands 2 cm short in x of the goal it is asked for.
    asked = LOW + (HIGH - LOW) * torch.rand(1000, 3)
    reached = asked - torch.tensor([0.02, 0.0, 0.0])
    tuples = build_tuples(
        iset,
        TensorDict({"asked_goal": asked, "reached_goal": reached}, [1000]),
        iset.make_encoder(),
    )
    result = train_distance_head(tuples, LOW, HIGH, DistanceConfig(steps=3000), progress=False)
    assert result.final_loss < 1e-4
    emb = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [len(iset)]))
    goal, _ = CEMGoalPlanner(result.head, LOW, HIGH, iterations=15).plan(
        emb[keys.INSTRUCTION_EMBEDDING]
    )
    # the head has learned the bias: the best goal to ask for is g* + 2 cm in x
    err = (goal - (iset.goals + torch.tensor([0.02, 0.0, 0.0]))).norm(dim=-1)
    assert err.mean() < 0.02, err
