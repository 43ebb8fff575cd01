"""Collection on a local Ray cluster on loopback through TorchRL's RayCollector: contiguous
episodes from each remote collector, the learner's weights reaching them, and a short training
run that learns FetchReach as the local path does."""

import pytest
import torch
from tensordict.nn import TensorDictSequential

from torchrl_goalmap import keys
from torchrl_goalmap.collectors.distributed import import_ray, ray_init_config
from torchrl_goalmap.collectors.local import make_collector, shutdown_collector
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import EnvFactory, make_env
from torchrl_goalmap.errors import ConfigError
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.modules.normalizer import NormalizerSnapshot
from torchrl_goalmap.workflows.train import train_policy

pytestmark = pytest.mark.slow

RAY = ["collector.backend=ray", "collector.workers=2"]


@pytest.fixture(scope="module")
def cluster():
    """One local cluster for the module's tests (starting one costs seconds)."""
    ray = import_ray()
    cfg = load_recipe(None, RAY).collector
    ray.init(**ray_init_config(cfg))
    yield ray
    ray.shutdown()


def _policy(env, noise: bool):
    agent = make_agent(env, (16,))
    snapshot = NormalizerSnapshot(agent.normalizer)
    parts = [agent.actor.collection_copy(snapshot)]
    if noise:
        parts.append(GaussianEpsilonNoise(env.action_spec))
    return agent, TensorDictSequential(*parts)


def test_remote_collectors_store_whole_episodes_and_receive_weights(cluster):
    cfg = load_recipe(None, [*RAY, "collector.frames_per_batch=200"]).collector
    env = make_env("FetchReach-v4", seed=0)
    agent, policy = _policy(env, noise=False)
    collector = make_collector(EnvFactory("FetchReach-v4"), 0, policy, cfg, 600, env=env)
    last = agent.actor.module.mlp[-1]
    batches = []
    try:
        for i, batch in enumerate(collector):
            batches.append(batch)
            if i == 0:  # every action becomes tanh(0.5): the output layer's weights zero
                with torch.no_grad():
                    last.weight.zero_()
                    last.bias.fill_(0.5)
                collector.update_policy_weights_(policy)
    finally:
        shutdown_collector(collector)
    assert len(batches) == 3
    for batch in batches:
        assert batch.shape == (2, 100), "one stacked share per remote collector"
        flat = batch.reshape(-1)
        done = flat["next", keys.DONE].squeeze(-1).nonzero().squeeze(-1)
        assert done.tolist() == [49, 99, 149, 199]
        episodes = flat.reshape(4, 50)
        goals = episodes[keys.GOAL]
        assert torch.all(goals == goals[:, :1]), "one goal per stored episode"
        assert len({tuple(g.tolist()) for g in goals[:, 0]}) == 4, "four different episodes"
        torch.testing.assert_close(
            episodes["next", keys.OBSERVATION][:, :-1], episodes[keys.OBSERVATION][:, 1:]
        )
        assert episodes[keys.IS_INIT][:, 0].all() and not episodes[keys.IS_INIT][:, 1:].any()
    # each remote collector keeps its env across batches: its next batch goes on from its last
    assert not torch.equal(batches[0][0][keys.GOAL][0], batches[0][1][keys.GOAL][0])
    constant = torch.full((4,), 0.5).tanh()
    first = batches[0][keys.ACTION].reshape(-1, 4)
    assert not torch.allclose(first, constant.expand_as(first))
    for batch in batches[1:]:
        actions = batch[keys.ACTION].reshape(-1, 4)
        torch.testing.assert_close(actions, constant.expand_as(actions))


def test_a_bad_env_raises_its_own_error_before_any_actor_starts(cluster):
    cfg = load_recipe(None, RAY).collector
    env = make_env("FetchReach-v4", seed=0)
    _, policy = _policy(env, noise=True)
    with pytest.raises(ValueError, match="action_frame"):
        make_collector(EnvFactory("FetchReach-v4", action_frame="sideways"), 0, policy, cfg, 100)


def test_training_with_ray_collection_learns_reach(cluster):
    """test_learning's networks and bar, with 2 remote collectors, on a shorter budget that the
    local path's learning curve is already past its rise by."""
    from test_learning import BUDGET

    recipe = load_recipe(None, [*BUDGET, "collector.total_frames=2000", *RAY])
    result = train_policy(recipe, progress=False)
    assert result.env_steps == 2000
    assert result.evals[-1]["success_rate"] >= 0.9


def test_without_ray_the_key_says_how_to_install_it(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ConfigError, match=r"distributed\]"):
        import_ray()
