"""optim.precision=bfloat16: the hidden layers under autocast, everything else float32."""

import pytest
import torch

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.errors import ConfigError
from torchrl_goalmap.modules import precision
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss


def _batch(env, n=256):
    td = env.rollout(n, break_when_any_done=False)
    td["next", keys.REWARD] = -(torch.rand(n, 1) < 0.7).float()
    return td


def _run(loss, agent, batch):
    params = list(agent.actor.parameters()) + list(agent.critic.parameters())
    for p in params:
        p.grad = None
    out = loss(batch.clone())
    (out["loss_actor"] + out["loss_value"]).backward()
    return out, torch.cat([p.grad.reshape(-1) for p in params])


@pytest.fixture()
def setup(reach_env):
    torch.manual_seed(0)
    agent = make_agent(reach_env, (64, 64))
    batch = _batch(reach_env)
    agent.normalizer.update(batch[keys.OBSERVATION], batch[keys.GOAL])
    with torch.no_grad():  # Q far from 0, where bfloat16 is coarse (resolution 0.125 at -16)
        agent.critic.module.mlp[-1].bias.add_(-16.0)
    return agent, GoalDDPGLoss(agent.actor, agent.critic), batch


def test_bfloat16_update_tracks_float32(setup):
    """Losses within a few per cent and gradients pointing the same way as float32's; but not
    identical (the hidden layers really ran in bfloat16); no autocast left on afterwards."""
    agent, loss, batch = setup
    f32, g32 = _run(loss, agent, batch)
    loss.hidden_dtype = torch.bfloat16
    bf16, gbf = _run(loss, agent, batch)
    assert not torch.is_autocast_enabled("cpu")
    for key in ("loss_actor", "loss_value", "pred_value", "target_value"):
        assert bf16[key].dtype == torch.float32, key
        torch.testing.assert_close(bf16[key], f32[key], rtol=0.03, atol=0.05)
    assert not torch.equal(bf16["pred_value"], f32["pred_value"])
    assert torch.nn.functional.cosine_similarity(gbf, g32, dim=0) > 0.99


def test_output_layer_keeps_float32_resolution(setup):
    """Q near -16 is not rounded to bfloat16's grid: the output layer runs in float32."""
    agent, loss, batch = setup
    loss.hidden_dtype = torch.bfloat16
    pred = loss(batch.clone())["pred_value"]
    off_grid = pred != pred.to(torch.bfloat16).float()
    assert off_grid.float().mean() > 0.9


def test_collection_and_evaluation_stay_float32(setup):
    """The actor called as a module (collection, evaluation) is untouched by the loss's dtype."""
    agent, loss, batch = setup
    before = agent.actor(batch.clone())[keys.ACTION]
    loss.hidden_dtype = torch.bfloat16
    loss(batch.clone())
    torch.testing.assert_close(agent.actor(batch.clone())[keys.ACTION], before, rtol=0, atol=0)


def test_other_networks_run_under_autocast_and_return_float32(reach_env):
    """A user's actor takes TorchRL's route; with bfloat16 its losses still come back float32."""
    from tensordict.nn import TensorDictModule
    from torch import nn

    agent = make_agent(reach_env, (32, 32))
    net = nn.Sequential(nn.Linear(13, 32), nn.ReLU(), nn.Linear(32, 4), nn.Tanh())

    class Actor(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, observation, goal):
            return self.net(torch.cat([observation, goal], -1))

    actor = TensorDictModule(Actor(), in_keys=[keys.OBSERVATION, keys.GOAL], out_keys=[keys.ACTION])
    actor.action_spec = reach_env.action_spec
    loss = GoalDDPGLoss(actor, agent.critic, hidden_dtype=torch.bfloat16)
    out = loss(_batch(reach_env, 32))
    assert out["loss_actor"].dtype == out["loss_value"].dtype == torch.float32
    out["loss_actor"].backward()
    assert net[0].weight.grad.abs().sum() > 0


def test_unknown_precision_names_the_valid_ones():
    with pytest.raises(
        ConfigError,
        match=r"'optim.precision': 'float16' is not a valid choice.*"
        r"valid: float32, bfloat16, auto",
    ):
        load_recipe(None, ["optim.precision=float16"])


@pytest.mark.parametrize(
    ("flags", "expected"),
    [((), None), (("avx512_bf16",), None), (("amx_bf16", "avx512_bf16"), torch.bfloat16)],
)
def test_auto_picks_bfloat16_only_with_amx(monkeypatch, flags, expected):
    monkeypatch.setattr(precision, "cpu_bf16_flags", lambda: flags)
    assert precision.hidden_dtype("auto") is expected
    assert precision.hidden_dtype("float32") is None
    assert precision.hidden_dtype("bfloat16") is torch.bfloat16


@pytest.mark.parametrize("kind", ["torchrl", "sequential"])
def test_mlp_forward_runs_hidden_layers_in_bfloat16_and_the_output_in_float32(kind):
    """Under ``bfloat16`` the hidden layers compute in bfloat16 and the last layer in float32:
    the output is float32, and not what float32 throughout gives."""
    from torch import nn
    from torchrl.modules import MLP

    torch.manual_seed(0)
    if kind == "torchrl":
        mlp = MLP(in_features=7, out_features=3, num_cells=[32, 32], activation_class=nn.ReLU)
    else:
        mlp = nn.Sequential(nn.Linear(7, 32), nn.ReLU(), nn.Linear(32, 3))
    seen = {}
    mlp[0].register_forward_hook(lambda m, a, out: seen.update(hidden=out.dtype))
    mlp[-1].register_forward_pre_hook(lambda m, a: seen.update(last_in=a[0].dtype))
    x = torch.randn(5, 7)
    out = precision.mlp_forward(mlp, x, torch.bfloat16)
    assert seen == {"hidden": torch.bfloat16, "last_in": torch.float32}
    assert out.dtype == torch.float32
    assert not torch.equal(out, precision.mlp_forward(mlp, x))
    torch.testing.assert_close(out, mlp(x), rtol=0.05, atol=0.05)


def test_actor_reads_swapped_parameters(reach_env):
    """``functional_call`` and ``to_module`` swaps reach the actor's computation (the loss runs
    its target networks that way)."""
    from tensordict import TensorDict

    agent = make_agent(reach_env, (16, 16))
    td = reach_env.reset()
    net = agent.actor.module
    zeros = {name: torch.zeros_like(p) for name, p in net.named_parameters()}
    # all weights and biases zero: tanh(0) = 0
    out = torch.func.functional_call(net, zeros, (td[keys.OBSERVATION], td[keys.GOAL]))
    assert torch.equal(out, torch.zeros_like(out))
    params = TensorDict.from_module(agent.actor)
    with params.apply(torch.zeros_like).to_module(agent.actor):
        swapped = agent.actor(td.clone())[keys.ACTION]
    assert torch.equal(swapped, torch.zeros_like(swapped))
    assert not torch.equal(agent.actor(td.clone())[keys.ACTION], swapped)  # restored
