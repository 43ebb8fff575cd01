"""The same recipe and seed give the same run, bit for bit on CPU: policy weights, training
curve, distance head, planned goals and summary — with one collector process and with two
(each worker's envs and exploration noise seeded from the recipe's seed)."""

import json

import pytest
import torch

from torchrl_goalmap.cli import main

pytestmark = pytest.mark.slow

RUN = [
    "policy.source=train",
    "collector.total_frames=200",
    "collector.frames_per_batch=100",
    "evaluation.every_frames=100",
    "evaluation.train_episodes=2",
    "evaluation.goal_pairs_episodes=4",
    "evaluation.episodes=2",
    "optim.updates_per_batch=10",
    "buffer.batch_size=64",
    "distance.steps=100",
    "policy.num_cells=[32]",
]
TIMES = {"wall_time_s", "wall_s", "train_s", "adapt_s", "distance_s", "seconds"}


def _without_times(value):
    if isinstance(value, dict):
        return {k: _without_times(v) for k, v in value.items() if not any(t in k for t in TIMES)}
    if isinstance(value, list):
        return [_without_times(v) for v in value]
    return value


def _run(out, workers: int) -> dict:
    args = ["run", "recipes/fetch_reach.yaml", *RUN, f"collector.workers={workers}"]
    assert main([*args, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    return {
        "summary": _without_times(summary),
        "policy": torch.load(out / "policy.pt", weights_only=True)["actor"],
        "head": torch.load(out / "distance_head.pt", weights_only=True)["state_dict"],
        "curve": (out / "metrics").rglob("*.csv"),
    }


# Two workers is the case with more to get wrong (each worker's streams); one worker, and a few
# thousand env steps: benchmarks/reproducibility.py.
@pytest.mark.parametrize("workers", [2])
def test_same_recipe_and_seed_give_the_same_run(tmp_path, workers):
    a, b = _run(tmp_path / "a", workers), _run(tmp_path / "b", workers)
    assert a["summary"] == b["summary"]
    for name in a["policy"]:
        assert torch.equal(a["policy"][name], b["policy"][name]), name
    for name in a["head"]:
        assert torch.equal(a["head"][name], b["head"][name]), name
    curves = [sorted(x["curve"]) for x in (a, b)]
    assert curves[0], "metrics written"
    for fa, fb in zip(*curves, strict=True):
        if "time" not in fa.name:
            assert fa.read_text() == fb.read_text(), fa.name
