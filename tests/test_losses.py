"""DDPG loss properties: separated gradients, lagging targets, the clipped TD target."""

import pytest
import torch
from torchrl.objectives import DDPGLoss, SoftUpdate

from torchrl_goalmap import keys
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.objectives.ddpg import (
    LOSS_TERMS,
    ClippedTD0Estimator,
    GoalDDPGLoss,
    ddpg_loss,
    set_value_estimator,
)


def _batch(env, n=32):
    td = env.rollout(n)
    td["next", keys.REWARD] = -torch.ones(n, 1)
    return td


def _setup(env, **kw):
    agent = make_agent(env, (32, 32))
    agent.normalizer.update(torch.randn(100, 10), torch.randn(100, 3))
    return agent, GoalDDPGLoss(agent.actor, agent.critic, **kw)


def _grads(params):
    return [p.grad for p in params]


def test_actor_loss_leaves_critic_gradients_untouched(reach_env):
    agent, loss = _setup(reach_env)
    out = loss(_batch(reach_env))
    out["loss_actor"].backward()
    assert all(g is None or g.abs().sum() == 0 for g in _grads(agent.critic.parameters()))
    assert any(g is not None and g.abs().sum() > 0 for g in _grads(agent.actor.parameters()))


def test_critic_loss_leaves_actor_gradients_untouched(reach_env):
    agent, loss = _setup(reach_env)
    out = loss(_batch(reach_env))
    out["loss_value"].backward()
    assert all(g is None or g.abs().sum() == 0 for g in _grads(agent.actor.parameters()))
    assert any(g is not None and g.abs().sum() > 0 for g in _grads(agent.critic.parameters()))


def test_target_parameters_lag(reach_env):
    agent, loss = _setup(reach_env)
    updater = SoftUpdate(loss, tau=0.1)
    target_before = loss.target_value_network_params.clone()
    with torch.no_grad():
        for p in agent.critic.parameters():
            p.add_(1.0)
    updater.step()
    online = loss.value_network_params
    learned = [k for k in online.keys(True, True) if "mlp" in str(k)]  # not the constant buffers
    assert learned
    for key in learned:
        target, before, now = loss.target_value_network_params[key], target_before[key], online[key]
        # moved a tenth of the way: lags behind the online parameters
        torch.testing.assert_close(target.data, 0.9 * before + 0.1 * now.data)
        assert not torch.allclose(target.data, now.data)


def test_target_is_clipped_to_the_return_range(reach_env):
    gamma = 0.9
    agent, loss = _setup(reach_env, gamma=gamma)
    batch = _batch(reach_env)
    with torch.no_grad():
        agent.critic.module.mlp[-1].bias.fill_(-1e3)  # a wildly pessimistic critic ...
        loss.target_value_network_params.update_(loss.value_network_params.data)
        low = loss(batch.clone())["target_value"]
        agent.critic.module.mlp[-1].bias.fill_(1e3)  # ... and a wildly optimistic one
        loss.target_value_network_params.update_(loss.value_network_params.data)
        high = loss(batch.clone())["target_value"]
    assert torch.allclose(low, torch.full_like(low, -1 / (1 - gamma)))
    assert torch.all(high <= 0)


def test_action_penalty_raises_actor_loss(reach_env):
    agent, loss0 = _setup(reach_env, action_l2=0.0)
    loss1 = GoalDDPGLoss(agent.actor, agent.critic, action_l2=1.0)
    batch = _batch(reach_env)
    a0, a1 = loss0(batch.clone())["loss_actor"], loss1(batch.clone())["loss_actor"]
    assert a1 > a0
    torch.testing.assert_close(a1 - a0, loss1(batch.clone())["action_l2"])


def _torchrl_forward(loss):
    """``DDPGLoss.forward`` on ``loss``: TorchRL's route, its TD target clipped as ``loss``
    clips it (a value estimator set through TorchRL's public setter) and the action penalty
    added to its actor loss."""
    estimator = ClippedTD0Estimator(
        gamma=loss.gamma,
        value_network=loss.actor_critic,
        clip_min=loss.clip[0],
        clip_max=loss.clip[1],
    )
    k = loss.tensor_keys
    estimator.set_keys(
        value=k.state_action_value, reward=k.reward, done=k.done, terminated=k.terminated
    )
    set_value_estimator(loss, estimator)

    def forward(td):
        out = DDPGLoss.forward(loss, td)
        action = loss.actor_network(td.select(*loss.actor_network.in_keys).copy())[keys.ACTION]
        l2 = (action / loss._action_max).pow(2).mean()
        out["loss_actor"] = out["loss_actor"] + loss.action_l2 * l2
        out["action_l2"] = l2.detach()
        return out

    return forward


def test_forward_equals_torchrl_ddpg_loss(reach_env):
    """``GoalDDPGLoss.forward`` (:func:`ddpg_loss` on the networks' outputs) gives the losses and
    the gradients of ``DDPGLoss.forward`` (TorchRL's route), with targets that differ from the
    online networks, some terminated transitions and a target clip that binds."""
    agent, loss = _setup(reach_env, gamma=0.9)
    batch = _batch(reach_env)
    batch["next", keys.REWARD] = -(torch.rand(32, 1) < 0.5).float()
    batch["next", "terminated"] = torch.rand(32, 1) < 0.3
    with torch.no_grad():
        agent.critic.module.mlp[-1].bias.add_(-12.0)  # some targets below -1/(1-γ): the clip binds
        loss.target_value_network_params.update_(loss.value_network_params.data)
        # targets that lag: the online nets move after the targets were made
        for p in list(agent.actor.parameters()) + list(agent.critic.parameters()):
            p.add_(0.05 * torch.randn_like(p))

    def run(forward):
        for p in list(agent.actor.parameters()) + list(agent.critic.parameters()):
            p.grad = None
        out = forward(batch.clone())
        (out["loss_actor"] + out["loss_value"]).backward()
        grads = [
            p.grad.clone() for p in list(agent.actor.parameters()) + list(agent.critic.parameters())
        ]
        return out, grads

    fast, fast_grads = run(loss.forward)
    ref, ref_grads = run(_torchrl_forward(loss))
    target = ref["target_value"]
    assert (target == -1 / (1 - 0.9)).any() and (target > -1 / (1 - 0.9)).any(), (
        "the clip should bind for some transitions, not all"
    )
    for key in ("loss_actor", "loss_value", "target_value", "pred_value"):
        torch.testing.assert_close(fast[key], ref[key])
    for g_fast, g_ref in zip(fast_grads, ref_grads, strict=True):
        torch.testing.assert_close(g_fast, g_ref)


def test_in_place_relus_give_the_losses_and_gradients_of_plain_ones(reach_env):
    """The actor's and critic's ReLUs run in place (a speed-up); the same weights with ordinary
    ReLUs give the same losses and gradients."""
    agent, loss = _setup(reach_env)
    relus = [
        m
        for net in (agent.actor, agent.critic)
        for m in net.modules()
        if isinstance(m, torch.nn.ReLU)
    ]
    assert len(relus) == 4 and all(m.inplace for m in relus)  # 2 hidden layers each
    batch = _batch(reach_env)
    params = list(agent.actor.parameters()) + list(agent.critic.parameters())

    def run():
        for p in params:
            p.grad = None
        out = loss(batch.clone())
        (out["loss_actor"] + out["loss_value"]).backward()
        return out, [p.grad.clone() for p in params]

    fast, fast_grads = run()
    for m in relus:
        m.inplace = False
    ref, ref_grads = run()
    for key in ("loss_actor", "loss_value", "target_value", "pred_value"):
        torch.testing.assert_close(fast[key], ref[key], rtol=0, atol=0)
    for g_fast, g_ref in zip(fast_grads, ref_grads, strict=True):
        torch.testing.assert_close(g_fast, g_ref, rtol=0, atol=0)


def test_actor_and_critic_scale_a_non_unit_box():
    """The actor maps tanh's [-1, 1] onto the action box; the critic reads actions divided by
    the box's bound."""
    from torchrl.data import Bounded

    from torchrl_goalmap.modules.actor import GoalConditionedActor
    from torchrl_goalmap.modules.critic import GoalConditionedCritic
    from torchrl_goalmap.modules.normalizer import GoalObsNormalizer

    spec = Bounded(0.0, 4.0, shape=(4,))
    norm = GoalObsNormalizer(10, 3)
    actor = GoalConditionedActor(spec, 10, 3, norm, num_cells=(16,))
    critic = GoalConditionedCritic(spec, 10, 3, norm, num_cells=(16,))
    obs, goal = torch.randn(64, 10) * 3, torch.randn(64, 3) * 3
    a = actor.module(obs, goal)
    assert (a >= 0).all() and (a <= 4).all() and (a > 1).any()
    x = norm.observation(obs), norm.goal(goal)
    q = critic.module(obs, goal, a)
    torch.testing.assert_close(q, critic.module.mlp(torch.cat([*x, a / 4], -1)))  # by |high|


def test_ddpg_loss_is_a_pure_function_of_the_networks():
    """The two halves on hand-made networks: the TD target is ``clip(r + γ Q′)``, zero past a
    terminal state; the actor half is ``−Q + l2`` and its penalty reads the action box."""
    from torchrl_goalmap.objectives.ddpg import Networks, Transitions

    x = torch.zeros(4, 2)
    nets = Networks(
        actor=lambda x: torch.full((x.shape[0], 1), 0.5, requires_grad=True),
        critic=lambda x, a: torch.full((x.shape[0], 1), -2.0, requires_grad=True),
        frozen_critic=lambda x, a: torch.full((x.shape[0], 1), -3.0),
        target_actor=lambda x: torch.zeros(x.shape[0], 1),
        target_critic=lambda x, a: torch.full((x.shape[0], 1), -40.0),
    )
    reward = torch.tensor([[-1.0], [0.0], [-1.0], [0.0]])
    terminated = torch.tensor([[False], [False], [True], [True]])
    terms = ddpg_loss(
        nets, Transitions(x, torch.zeros(4, 1), x, reward, terminated),
        gamma=0.5, clip=(-10.0, 0.0), action_l2=2.0, action_scale=torch.tensor([0.25]),
    )  # fmt: skip
    torch.testing.assert_close(terms.target_value, torch.tensor([-10.0, -10.0, -1.0, 0.0]))
    torch.testing.assert_close(terms.pred_value, torch.full((4,), -2.0))
    torch.testing.assert_close(terms.loss_value, torch.tensor((64 + 64 + 1 + 4) / 4))
    torch.testing.assert_close(terms.action_l2, torch.tensor(4.0))  # (0.5 / 0.25)²
    torch.testing.assert_close(terms.loss_actor, torch.tensor(3.0 + 2.0 * 4.0))
    assert LOSS_TERMS == tuple(terms._fields)


def test_other_actor_modules_take_torchrls_route(reach_env):
    """A user's own actor module (not this package's) still trains: the loss falls back to
    ``DDPGLoss.forward``."""
    from tensordict.nn import TensorDictModule
    from torch import nn

    agent = make_agent(reach_env, (32, 32))

    class Linear(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = nn.Linear(13, 4)

        def forward(self, observation, goal):
            return torch.tanh(self.net(torch.cat([observation, goal], -1)))

    actor = TensorDictModule(
        Linear(), in_keys=[keys.OBSERVATION, keys.GOAL], out_keys=[keys.ACTION]
    )
    actor.action_spec = reach_env.action_spec
    loss = GoalDDPGLoss(actor, agent.critic)
    batch = _batch(reach_env)
    assert not loss.own_networks
    out, ref = loss(batch.clone()), _torchrl_forward(loss)(batch.clone())
    for term in LOSS_TERMS:
        torch.testing.assert_close(out[term], ref[term])
    out["loss_actor"].backward()
    assert actor.module.net.weight.grad.abs().sum() > 0

    from torchrl_goalmap.training.policy import Updater

    before = actor.module.net.weight.detach().clone()
    Updater(loss, lr_actor=1e-3, lr_critic=1e-3, tau=0.05).update(batch)
    assert not torch.equal(actor.module.net.weight, before)


def test_forward_follows_target_updates_and_loads(reach_env):
    """The target networks ``forward`` runs track ``SoftUpdate`` steps and ``load_state_dict``,
    and the loss's state dict holds nothing beyond ``DDPGLoss``'s."""
    agent, loss = _setup(reach_env)
    batch = _batch(reach_env)
    keys_before = set(loss.state_dict())
    assert not any("value_estimator" in k for k in keys_before)  # the clip is the loss's own
    loss(batch.clone())
    assert set(loss.state_dict()) == keys_before
    # a train state written while the loss kept a TorchRL value estimator still loads
    legacy = {**loss.state_dict(), "_value_estimator.gamma": torch.tensor(0.98)}
    loss.load_state_dict(legacy)
    updater = SoftUpdate(loss, tau=0.5)
    saved = {k: v.clone() for k, v in loss.state_dict().items()}
    with torch.no_grad():
        for p in list(agent.actor.parameters()) + list(agent.critic.parameters()):
            p.add_(0.1 * torch.randn_like(p))
    updater.step()
    reference = _torchrl_forward(loss)
    torch.testing.assert_close(
        loss(batch.clone())["target_value"], reference(batch.clone())["target_value"]
    )
    loss.load_state_dict(saved, strict=False)  # the reference added TorchRL's estimator
    torch.testing.assert_close(
        loss(batch.clone())["target_value"], reference(batch.clone())["target_value"]
    )


def test_updater_adam_matches_default_adam_and_resumes_its_own_states(reach_env):
    """``Updater``'s Adam (fused on CPU) moves the parameters as ``torch.optim.Adam``'s default
    implementation does over several updates, a state it saved resumes exactly, and a state of
    another layout is refused."""
    import copy
    from types import SimpleNamespace

    from torchrl_goalmap.training.policy import Updater, adam_implementation

    cfg = SimpleNamespace(lr_actor=1e-3, lr_critic=1e-3, tau=0.05)
    torch.manual_seed(0)
    agent, loss = _setup(reach_env)
    torch.manual_seed(0)
    _, ref_loss = _setup(reach_env)
    start = copy.deepcopy(list(loss.parameters()))
    updater = Updater(loss, **vars(cfg))
    assert adam_implementation(list(loss.parameters())) == {"fused": True, "foreach": False}
    # the trainable tensors only: not the action-box buffers beside them
    stepped = [p for g in updater.optim.param_groups for p in g["params"]]
    tensors = [
        *loss.actor_network_params.values(True, True),
        *loss.value_network_params.values(True, True),
    ]
    assert any(not t.requires_grad for t in tensors)
    assert [id(p) for p in stepped] == [id(t) for t in tensors if t.requires_grad]
    params = list(ref_loss.actor_network_params.values(True, True)) + list(
        ref_loss.value_network_params.values(True, True)
    )
    ref_optim = torch.optim.Adam(params, lr=1e-3)  # the default (per-tensor loop on CPU)
    batch = _batch(reach_env)
    for _ in range(5):
        updater.update(batch.clone())
        out = ref_loss(batch.clone())
        (out["loss_actor"] + out["loss_value"]).backward()
        ref_optim.step()
        ref_optim.zero_grad(set_to_none=True)
    moved = False
    for p, q in zip(loss.parameters(), ref_loss.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    for p, q in zip(loss.parameters(), start, strict=True):
        moved |= not torch.equal(p, q)
    assert moved, "five updates should move the parameters"

    def fresh_updater(normalizer):  # the normaliser is saved beside the updater (train state)
        new_agent, new_loss = _setup(reach_env)
        new_agent.normalizer.load_state_dict(normalizer.state_dict())
        return Updater(new_loss, **vars(cfg))

    # a state of this updater resumes exactly: the next update is the uninterrupted run's
    resumed = fresh_updater(agent.normalizer)
    resumed.load_state_dict(copy.deepcopy(updater.state_dict()))
    for u in (updater, resumed):
        u.update(batch.clone())
    for p, q in zip(updater.loss.parameters(), resumed.loss.parameters(), strict=True):
        torch.testing.assert_close(p, q)

    # a state of another layout (an Adam per network, of an earlier version) is refused
    from torchrl_goalmap.errors import CheckpointError

    old = {"loss": loss.state_dict(), "optim_actor": {}, "optim_critic": {}}
    with pytest.raises(CheckpointError, match="expected 'loss' and 'optim'"):
        fresh_updater(agent.normalizer).load_state_dict(old)


def test_updater_uses_a_group_per_network_when_learning_rates_differ(reach_env):
    """Different learning rates: one Adam, a group per network, each network at its own rate
    (a first Adam step moves each parameter by about its learning rate); a state saved under
    equal rates loads into it (a resume whose recipe changes a rate) and keeps the new rates."""

    from torchrl_goalmap.training.policy import Updater

    _, loss = _setup(reach_env)
    saved = Updater(_setup(reach_env)[1], lr_actor=1e-3, lr_critic=1e-3, tau=0.05).state_dict()
    updater = Updater(loss, lr_actor=1e-4, lr_critic=1e-2, tau=0.05)
    updater.load_state_dict(saved)
    assert [g["lr"] for g in updater.optim.param_groups] == [1e-4, 1e-2]
    actor_w = loss.actor_network.module.mlp[0].weight
    critic_w = loss.value_network.module.mlp[0].weight
    before = actor_w.detach().clone(), critic_w.detach().clone()
    updater.update(_batch(reach_env))
    steps = [(w - b).abs().max().item() for w, b in zip((actor_w, critic_w), before, strict=True)]
    assert steps[0] == pytest.approx(1e-4, rel=0.05) and steps[1] == pytest.approx(1e-2, rel=0.05)


def test_updater_refuses_a_state_of_other_networks(reach_env):
    from types import SimpleNamespace

    from torchrl_goalmap.errors import CheckpointError
    from torchrl_goalmap.training.policy import Updater

    cfg = SimpleNamespace(lr_actor=1e-3, lr_critic=1e-3, tau=0.05)
    state = Updater(_setup(reach_env)[1], **vars(cfg)).state_dict()
    state["optim"]["param_groups"][0]["params"] = state["optim"]["param_groups"][0]["params"][:-2]
    target = Updater(_setup(reach_env)[1], **vars(cfg))
    with pytest.raises(CheckpointError, match="does not fit these networks"):
        target.load_state_dict(state)


def test_renamed_keys_reach_forward_after_a_first_update(reach_env):
    """``set_keys`` after the loss has run: ``forward`` reads the new reward key, as
    TorchRL's route does."""
    _, loss = _setup(reach_env)
    batch = _batch(reach_env)
    loss(batch.clone())
    batch["next", "bonus"] = torch.zeros(32, 1)  # reward 0 instead of -1: other targets
    loss.set_keys(reward="bonus")
    fast, ref = loss(batch.clone()), _torchrl_forward(loss)(batch.clone())
    torch.testing.assert_close(fast["target_value"], ref["target_value"])
    loss.set_keys(reward="reward")
    assert not torch.allclose(loss(batch.clone())["target_value"], fast["target_value"])
