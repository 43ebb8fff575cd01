"""Multi-process collection keeps every episode contiguous once flattened, and ships the
normaliser statistics to the workers with the weights."""

from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictSequential

from torchrl_goalmap import keys
from torchrl_goalmap.collectors.local import make_collector, ships_weights, shutdown_collector
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import EnvFactory, make_env
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.modules.normalizer import NormalizerSnapshot

# each kind with workers of several envs (a worker of one env is the simpler case of it), and
# one worker of a vector env
LAYOUTS = [("sync", 2, 2), ("async", 2, 2), ("sync", 1, 4)]


def test_every_recipes_collection_layout_is_tested_here():
    """The recipe smoke tests run one worker; the recipes' own layouts are collected here."""
    for recipe in sorted((Path(__file__).parents[1] / "recipes").glob("*.yaml")):
        cfg = load_recipe(recipe).collector
        if cfg.backend == "local" and cfg.workers > 1:
            assert (cfg.kind, cfg.workers, cfg.envs_per_worker) in LAYOUTS, recipe.name


@pytest.mark.parametrize("mode,workers,envs", LAYOUTS)
def test_workers_store_whole_contiguous_episodes_and_act_with_the_learners_weights(
    mode, workers, envs
):
    """Every batch holds whole episodes, each contiguous; and the learner's in-place weight
    changes reach the workers' actors as train_policy makes them (Adam steps in place, then
    ``update_policy_weights_``). torchrl keeps the weights in shared memory: the weights part
    passes without the call too (checked), so it holds that property, and that the actor's MLP
    reads its parameters at each call."""
    cfg = load_recipe(
        None,
        [
            f"collector.workers={workers}",
            "collector.frames_per_batch=200",
            f"collector.kind={mode}",
            f"collector.envs_per_worker={envs}",
        ],
    ).collector
    env = make_env("FetchReach-v4", seed=0)
    agent = make_agent(env, (16,))
    # no exploration noise: after the weight change every action is one constant
    policy = TensorDictSequential(agent.actor.collection_copy(NormalizerSnapshot(agent.normalizer)))
    # async: a worker may hand in one batch collected before the change, so the last of five
    # batches is the first one certain to be collected after it
    collector = make_collector(EnvFactory("FetchReach-v4"), 0, policy, cfg, 1000, env=env)
    last = agent.actor.module.mlp[-1]
    batches = []
    try:
        for i, batch in enumerate(collector):
            batches.append(batch.reshape(-1))
            if i == 0:  # every action becomes tanh(0.5): the output layer's weights zero
                with torch.no_grad():
                    last.weight.zero_()
                    last.bias.fill_(0.5)
                if ships_weights(cfg):  # as train_policy: an in-process collector shares them
                    collector.update_policy_weights_(policy)
    finally:
        shutdown_collector(collector)
    assert len(batches) == 5
    for flat in batches:
        assert flat.shape == (200,)
        done = flat["next", keys.DONE].squeeze(-1).nonzero().squeeze(-1)
        assert done.tolist() == [49, 99, 149, 199]
        goals = flat[keys.GOAL].reshape(4, 50, 3)
        assert torch.all(goals == goals[:, :1]), "one goal per stored episode"
        assert len({tuple(g.tolist()) for g in goals[:, 0]}) == 4, "four different episodes"
        # within an episode each step starts where the previous one ended
        episodes = flat.reshape(4, 50)
        torch.testing.assert_close(
            episodes["next", keys.OBSERVATION][:, :-1], episodes[keys.OBSERVATION][:, 1:]
        )
        assert episodes[keys.IS_INIT][:, 0].all() and not episodes[keys.IS_INIT][:, 1:].any()
    constant = torch.full((4,), 0.5).tanh()
    first, final = (b[keys.ACTION].reshape(-1, 4) for b in (batches[0], batches[-1]))
    assert not torch.allclose(first, constant.expand_as(first))
    torch.testing.assert_close(final, constant.expand_as(final))


def test_snapshot_holds_current_statistics_as_buffers():
    env = make_env("FetchReach-v4", seed=0)
    agent = make_agent(env, (16,))
    snapshot = NormalizerSnapshot(agent.normalizer)
    copy = agent.actor.collection_copy(snapshot)
    agent.normalizer.update(torch.randn(500, 10) * 3 + 1, torch.randn(500, 3))
    td = env.reset()
    assert not torch.allclose(copy(td.clone())[keys.ACTION], agent.actor(td.clone())[keys.ACTION])
    snapshot.sync_from(agent.normalizer)
    torch.testing.assert_close(copy(td.clone())[keys.ACTION], agent.actor(td.clone())[keys.ACTION])
    names = {name for name, _ in copy.named_buffers()}
    assert any("observation_mean" in n for n in names), "statistics travel with the weights"
    assert not any("observation_mean" in n for n, _ in agent.actor.named_buffers()), (
        "the learner's actor keeps them out of its parameters"
    )
    shared = dict(copy.named_parameters())
    assert all(p is shared[n] for n, p in agent.actor.named_parameters())
