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


def _modules_forward(mlp, x, dtype):
    """``mlp_forward`` as it ran before the functional route: through the modules."""
    if dtype is None:
        return mlp(x)
    layers = list(mlp)
    with torch.autocast("cpu", dtype=dtype):
        for layer in layers[:-1]:
            x = layer(x)
    return layers[-1](x.float())


@pytest.mark.parametrize("dtype", [None, torch.bfloat16])
@pytest.mark.parametrize("kind", ["torchrl", "sequential", "sequential_inplace"])
def test_mlp_forward_through_functionals_is_the_modules_computation(kind, dtype):
    """The same outputs and gradients, bit for bit, as the modules give."""
    from torch import nn
    from torchrl.modules import MLP

    torch.manual_seed(0)
    if kind == "torchrl":
        mlp = MLP(
            in_features=7,
            out_features=3,
            num_cells=[32, 32],
            activation_class=nn.ReLU,
            activation_kwargs={"inplace": True},
        )
    else:
        inplace = kind == "sequential_inplace"
        mlp = nn.Sequential(nn.Linear(7, 32), nn.ReLU(inplace), nn.Linear(32, 3))
    assert precision._linear_relu_layers(mlp) is not None  # the functional route
    x = torch.randn(5, 7)
    grads = []
    for run in (precision.mlp_forward, _modules_forward):
        mlp.zero_grad(set_to_none=True)
        out = run(mlp, x, dtype)
        out.square().sum().backward()
        grads.append((out.detach(), [p.grad.clone() for p in mlp.parameters()]))
    (out_f, g_f), (out_m, g_m) = grads
    assert out_f.dtype == torch.float32
    assert torch.equal(out_f, out_m)
    assert all(torch.equal(a, b) for a, b in zip(g_f, g_m, strict=True))


def test_mlp_forward_runs_hooks_and_other_layers_as_modules():
    from torch import nn

    torch.manual_seed(0)
    mlp = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    x = torch.randn(3, 4)
    seen = []
    handle = mlp[2].register_forward_hook(lambda module, args, out: seen.append(out.shape))
    assert precision._linear_relu_layers(mlp) is None
    precision.mlp_forward(mlp, x)
    assert seen == [torch.Size([3, 2])]  # the hook ran
    handle.remove()
    assert precision._linear_relu_layers(mlp) is not None
    # a global hook, too
    handle = nn.modules.module.register_module_forward_hook(lambda *a: seen.append("global"))
    try:
        precision.mlp_forward(mlp, x)
    finally:
        handle.remove()
    assert "global" in seen
    # other activations, another layout, a shaped output: the module's own forward
    for other in (
        nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 2)),
        nn.Sequential(nn.Linear(4, 8), nn.ReLU()),
        nn.Sequential(),
    ):
        assert precision._linear_relu_layers(other) is None
    from torchrl.modules import MLP

    shaped = MLP(in_features=4, out_features=(2, 3), num_cells=[8])
    assert precision._linear_relu_layers(shaped) is None
    assert precision.mlp_forward(shaped, x).shape == (3, 2, 3)


def test_mlp_forward_sees_hooks_and_layers_changed_after_its_first_call():
    """The layout is kept between calls: a hook registered later (forward, pre-forward, backward;
    on a layer or the MLP), a layer swapped in, and a deep copy's own hooks all take effect."""
    import copy

    from torch import nn

    torch.manual_seed(0)
    mlp = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    x = torch.randn(3, 4, requires_grad=True)
    precision.mlp_forward(mlp, x)  # the layout is worked out and kept
    assert precision._linear_relu_layers(mlp) is not None
    seen = []
    for register in (
        lambda: mlp[2].register_forward_hook(lambda *a: seen.append("forward")),
        lambda: mlp.register_forward_pre_hook(lambda *a: seen.append("pre")),
        lambda: mlp[0].register_full_backward_hook(lambda *a: seen.append("backward")),
    ):
        handle = register()
        precision.mlp_forward(mlp, x).sum().backward()
        handle.remove()
    assert seen == ["forward", "pre", "backward"]
    assert precision._linear_relu_layers(mlp) is not None  # hooks gone: the functional route
    twin = copy.deepcopy(mlp)
    precision.mlp_forward(twin, x)
    twin[2].register_forward_hook(lambda *a: seen.append("twin"))
    precision.mlp_forward(mlp, x)
    precision.mlp_forward(twin, x)
    assert seen[3:] == ["twin"]  # the copy's hook ran, on the copy's calls only
    mlp[1] = nn.Tanh()  # a layer swapped in: the module computes from then on
    assert precision._linear_relu_layers(mlp) is None
    torch.testing.assert_close(precision.mlp_forward(mlp, x), mlp(x), rtol=0, atol=0)
    mlp[1] = nn.ReLU()
    assert precision._linear_relu_layers(mlp) is not None


def test_actor_reads_swapped_parameters(reach_env):
    """``functional_call`` and ``to_module`` swaps reach the functional route: each parameter
    is read at the call, as the module reads it."""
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
