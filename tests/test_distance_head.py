"""The distance head fits a synthetic mapping, its argmin recovers the demonstrated goals, and
a few demonstrations of a simple instruction-to-goal map carry over to unseen instructions."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.config import DistanceConfig
from torchrl_goalmap.data.instructions import NUMERIC, InstructionSet, load_demonstrations
from torchrl_goalmap.errors import CheckpointError
from torchrl_goalmap.modules.distance_head import (
    DistanceHead,
    load_distance_head,
    save_distance_head,
)
from torchrl_goalmap.modules.planner import CEMGoalPlanner
from torchrl_goalmap.training.distance import (
    build_tuples,
    retrain_instruction_halves,
    train_distance_head,
    train_distance_heads,
)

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


def _biased_tuples(iset, bias, n=1000):
    asked = LOW + (HIGH - LOW) * torch.rand(n, 3)
    pairs = TensorDict({"asked_goal": asked, "reached_goal": asked - torch.tensor(bias)}, [n])
    return build_tuples(iset, pairs, iset.make_encoder())


@pytest.mark.slow
def test_heads_trained_together_each_fit_their_own_set_as_one_fit_alone():
    """Two sets whose policies miss in opposite directions, trained as one stacked update: each
    head learns its own set's bias, and fits it as well as a head trained alone."""
    torch.manual_seed(0)
    iset = load_demonstrations("fetch_reach_places.jsonl")
    biases = ([0.02, 0.0, 0.0], [-0.02, 0.0, 0.0])
    sets = [_biased_tuples(iset, b) for b in biases]
    cfg = DistanceConfig(steps=1000)
    together = train_distance_heads(sets, LOW, HIGH, cfg)
    alone = train_distance_head(sets[1], LOW, HIGH, cfg, progress=False)
    emb = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [len(iset)]))
    for result, bias in zip(together, biases, strict=True):
        assert result.final_loss < max(2 * alone.final_loss, 1e-4)
        goal, _ = CEMGoalPlanner(result.head, LOW, HIGH, iterations=15).plan(
            emb[keys.INSTRUCTION_EMBEDDING]
        )
        err = (goal - (iset.goals + torch.tensor(bias))).norm(dim=-1)
        assert err.mean() < 0.02, err


@pytest.mark.slow
@pytest.mark.parametrize("batch_size", [512, 0])
def test_a_retrained_instruction_half_keeps_the_goal_half_and_learns_its_own_set(batch_size):
    """Each fold keeps the head's r(g) to the bit and fits s(c) to its own demonstrations in
    its ``fold_steps``: a set whose goals are moved 3 cm plans 3 cm away, the unmoved one where
    the head does; whether the head itself was fitted by minibatches or over every tuple."""
    torch.manual_seed(0)
    iset = load_demonstrations("fetch_reach_places.jsonl")
    shift = torch.tensor([0.0, 0.03, 0.0])
    moved = iset.subset(list(iset.instructions), (iset.goals + shift).tolist())
    cfg = DistanceConfig(steps=3000 if batch_size else 1000, batch_size=batch_size)
    head = train_distance_head(_biased_tuples(iset, [0.02, 0, 0]), LOW, HIGH, cfg).head
    sets = [_biased_tuples(s, [0.02, 0, 0]) for s in (iset, moved)]
    same, shifted = retrain_instruction_halves(head, sets, cfg)
    for fold in (same, shifted):
        for a, b in zip(
            fold.module.reached.parameters(), head.module.reached.parameters(), strict=True
        ):
            assert torch.equal(a, b)
    emb = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [len(iset)]))
    plans = [
        CEMGoalPlanner(h, LOW, HIGH, iterations=15).plan(emb[keys.INSTRUCTION_EMBEDDING])[0]
        for h in (head, same, shifted)
    ]
    assert (plans[1] - plans[0]).norm(dim=-1).max() < 0.01
    assert ((plans[2] - plans[0]) - shift).norm(dim=-1).max() < 0.01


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
    result = train_distance_head(tuples, LOW, HIGH, DistanceConfig(steps=1000), progress=False)
    assert result.final_loss < 1e-4
    emb = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [len(iset)]))
    goal, _ = CEMGoalPlanner(result.head, LOW, HIGH, iterations=15).plan(
        emb[keys.INSTRUCTION_EMBEDDING]
    )
    # the head has learned the bias: the best goal to ask for is g* + 2 cm in x
    err = (goal - (iset.goals + torch.tensor([0.02, 0.0, 0.0]))).norm(dim=-1)
    assert err.mean() < 0.02, err
    assert result.reached_gain > 0.8  # held-out pairs confirm the bias: r's correction stays


@pytest.mark.slow
def test_offsets_no_fit_predicts_are_not_compensated():
    """A policy whose offsets are noise of the episode (3 cm, independent of the goal): the
    held-out pairs give r's correction a gain near 0, and the planner asks for g* itself."""
    torch.manual_seed(0)
    iset = load_demonstrations("fetch_reach_places.jsonl")
    asked = LOW + (HIGH - LOW) * torch.rand(1000, 3)
    reached = asked + 0.03 * torch.randn(1000, 3)
    pairs = TensorDict({"asked_goal": asked, "reached_goal": reached}, [1000])
    tuples = build_tuples(iset, pairs, iset.make_encoder())
    result = train_distance_head(tuples, LOW, HIGH, DistanceConfig(steps=500), progress=False)
    assert result.reached_gain < 0.3
    emb = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [len(iset)]))
    goal, _ = CEMGoalPlanner(result.head, LOW, HIGH, iterations=15).plan(
        emb[keys.INSTRUCTION_EMBEDDING]
    )
    assert (goal - iset.goals).norm(dim=-1).max() < 0.01
    assert result.reached_gain_from == "200 held-out (g, g′) pairs"
    # without held-out pairs the correction is kept whole, and the result says why
    whole = DistanceConfig(steps=5, calibration_pairs=0.0)
    kept = train_distance_head(tuples, LOW, HIGH, whole, progress=False)
    assert kept.reached_gain == 1.0 and "calibration_pairs=0" in kept.reached_gain_from
    few = train_distance_head(tuples[:9], LOW, HIGH, DistanceConfig(steps=5), progress=False)
    assert few.reached_gain == 1.0 and "fewer than 10" in few.reached_gain_from
    plain = DistanceConfig(steps=5, output="norm")
    assert train_distance_head(tuples, LOW, HIGH, plain, progress=False).reached_gain is None


def _affine_set(n: int, seed: int) -> tuple[InstructionSet, torch.Tensor, torch.Tensor]:
    """Codes ``A·g + b`` of ``n`` goals uniform in the box, far from unit scale: 5 numbers each."""
    g = torch.Generator().manual_seed(seed)
    A, b = 7.0 * torch.randn(5, 3, generator=g), 30.0 + 5.0 * torch.randn(5, generator=g)
    goals = LOW + (HIGH - LOW) * torch.rand(n, 3, generator=g)
    codes = goals @ A.T + b
    return InstructionSet(NUMERIC, codes.tolist(), codes, goals), A, b


def _pairs(n: int = 64) -> TensorDict:
    """A policy that lands 1 cm beyond every goal it is asked for along x."""
    asked = LOW + (HIGH - LOW) * torch.rand(n, 3, generator=torch.Generator().manual_seed(1))
    return TensorDict(
        {"asked_goal": asked, "reached_goal": asked + torch.tensor([0.01, 0.0, 0.0])}, [n]
    )


def test_the_linear_path_starts_at_the_least_squares_fit():
    demos, _, _ = _affine_set(8, 0)
    head = DistanceHead(5, LOW, HIGH)
    head.fit_demonstrations(demos.codes, demos.goals)
    with torch.no_grad():
        s = head.module._demonstrated(demos.codes)
    # the MLP residual starts at zero, so s(c) is the linear map alone: exact on an affine set
    assert (s - demos.goals).norm(dim=-1).max() < 1e-3


@pytest.mark.parametrize("path, bound", [("linear+mlp", 0.005), ("mlp", None)])
def test_eight_demonstrations_of_an_affine_map_carry_over_to_unseen_codes(path, bound):
    torch.manual_seed(0)  # the head's initialisation: the same whatever ran before
    demos, _, _ = _affine_set(8, 0)
    unseen, _, _ = _affine_set(200, 0)
    unseen = InstructionSet(NUMERIC, [], unseen.codes[8:], unseen.goals[8:])
    tuples = build_tuples(demos, _pairs(), demos.make_encoder())
    cfg = DistanceConfig(steps=300, instruction_path=path)
    head = train_distance_head(tuples, LOW, HIGH, cfg, progress=False).head
    with torch.no_grad():
        err = (head.module._demonstrated(unseen.codes) - unseen.goals).norm(dim=-1)
    if bound is not None:
        assert err.median() < bound
    else:  # the paper's MLP alone, on codes of this scale, does not: the comparison is real
        assert err.median() > 0.015  # 0.024-0.031 over initial seeds 0-4; the linear path ~0


def test_the_anchors_pin_both_halves_to_the_goals_they_stand_for():
    demos, _, _ = _affine_set(8, 0)
    tuples = build_tuples(demos, _pairs(), demos.make_encoder())
    head = train_distance_head(tuples, LOW, HIGH, DistanceConfig(steps=300), progress=False).head
    pairs = _pairs()
    with torch.no_grad():
        reached = head.module._reached(pairs["asked_goal"])
        demonstrated = head.module._demonstrated(demos.codes)
    assert (reached - pairs["reached_goal"]).norm(dim=-1).median() < 0.005
    assert (demonstrated - demos.goals).norm(dim=-1).max() < 0.005


def test_a_saved_head_plans_the_same_after_loading(tmp_path):
    demos, _, _ = _affine_set(8, 0)
    tuples = build_tuples(demos, _pairs(), demos.make_encoder())
    head = train_distance_head(tuples, LOW, HIGH, DistanceConfig(steps=50), progress=False).head
    save_distance_head(head, tmp_path / "head.pt", task="FetchReach-v4")
    again = load_distance_head(tmp_path / "head.pt", 5)
    goals = LOW + (HIGH - LOW) * torch.rand(16, 3)
    with torch.no_grad():
        assert torch.equal(
            head.distance(demos.codes[:1].expand(16, -1), goals),
            again.distance(demos.codes[:1].expand(16, -1), goals),
        )


def test_a_head_of_the_earlier_format_is_a_clear_error(tmp_path):
    checkpoint.save({"format": "torchrl_goalmap.distance/1", "state_dict": {}}, tmp_path / "h.pt")
    with pytest.raises(CheckpointError, match="distance/1"):
        load_distance_head(tmp_path / "h.pt", 5)


def test_an_unknown_instruction_path_names_the_valid_ones():
    with pytest.raises(ValueError, match="linear\\+mlp, mlp"):
        DistanceHead(5, LOW, HIGH, instruction_path="quadratic")


def test_a_full_batch_step_is_the_anchored_loss_over_every_tuple():
    """batch_size=0 on the separable head: its loss over the (pairs x demonstrations) grid is
    the anchored loss over all the tuples, computed once per pair and per demonstration."""
    from torchrl_goalmap.training import distance as D

    torch.manual_seed(0)
    iset = load_demonstrations("fetch_reach_places.jsonl")
    asked = LOW + (HIGH - LOW) * torch.rand(30, 3)
    pairs = TensorDict({"asked_goal": asked, "reached_goal": asked + 0.01}, [30])
    tuples = build_tuples(iset, pairs, iset.make_encoder())
    head, kept, _, _ = D._new_head(tuples, LOW, HIGH, DistanceConfig(calibration_pairs=0.0))
    columns = {k: kept[k] for k in D._STEP_KEYS}
    crossed = D._crossed(columns)
    assert crossed["embedding"].shape[0] == len(iset) and crossed["asked"].shape[0] == 30
    torch.testing.assert_close(
        D._crossed_loss(head, crossed, 1.0), D.anchored_loss(head, columns, 1.0)
    )
    assert D._crossed({k: v[:-1] for k, v in columns.items()}) is None  # not a whole grid
    fitted = train_distance_head(
        tuples, LOW, HIGH, DistanceConfig(batch_size=0, steps=300), progress=False
    )
    goals = fitted.head.module._demonstrated(crossed["embedding"])
    assert (goals - crossed["target"]).norm(dim=-1).max() < 0.02  # s(c) at each g*


def test_a_batch_of_at_least_every_tuple_is_the_full_batch_fit():
    """batch_size at or past the number of tuples takes every tuple every step, as 0 does: the
    same head to the bit, not a resample of the tuples with replacement."""
    torch.manual_seed(0)
    iset = load_demonstrations("fetch_reach_places.jsonl")
    asked = LOW + (HIGH - LOW) * torch.rand(30, 3)
    pairs = TensorDict({"asked_goal": asked, "reached_goal": asked + 0.01}, [30])
    tuples = build_tuples(iset, pairs, iset.make_encoder())
    heads = []
    for batch_size in (0, 10 * tuples.shape[0]):
        torch.manual_seed(1)
        cfg = DistanceConfig(batch_size=batch_size, steps=20)
        heads.append(train_distance_head(tuples, LOW, HIGH, cfg, progress=False).head)
    for a, b in zip(heads[0].parameters(), heads[1].parameters(), strict=True):
        assert torch.equal(a, b)
