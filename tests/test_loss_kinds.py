"""``loss.kind``: TorchRL's off-policy losses on the goal-conditioned networks, one updater."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.errors import CheckpointError, ConfigError
from torchrl_goalmap.modules.actor import StochasticGoalActor
from torchrl_goalmap.modules.agent import load_policy, make_agent, save_policy
from torchrl_goalmap.objectives.off_policy import LOSS_KINDS, critic_loss_key, network_shape
from torchrl_goalmap.training.factories import agent_shape, make_exploration, make_loss
from torchrl_goalmap.training.policy import Updater


def _batch(env, n=40):
    td = env.rollout(n)
    td["next", keys.REWARD] = -(torch.rand(n, 1) < 0.7).float()
    return td


def _parts(env, kind, *overrides):
    recipe = load_recipe(
        "recipes/fetch_reach.yaml", [f"loss.kind={kind}", "policy.num_cells=[32,32]", *overrides]
    )
    agent = make_agent(env, recipe.policy.num_cells, shape=agent_shape(recipe.loss, recipe.policy))
    agent.normalizer.update(torch.randn(100, 10), torch.randn(100, 3))
    loss = make_loss(agent, recipe.loss, recipe.optim, (-1.0, 0.0))
    return recipe, agent, loss, Updater.from_sections(loss, recipe.optim, recipe.loss)


@pytest.mark.parametrize("kind", LOSS_KINDS)
def test_every_kind_updates_actor_and_critic_with_finite_losses(reach_env, kind):
    norm = ["policy.critic_norm=batch"] if kind == "crossq" else []
    _, agent, loss, updater = _parts(reach_env, kind, *norm)
    batch = _batch(reach_env)
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]
    critic = loss.qvalue_network_params if kind != "ddpg" else loss.value_network_params
    critic_before = critic.detach().clone()
    for _ in range(2):  # TD3 steps its actor on the first of every two updates
        out = updater.update(batch.clone())
    assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_value"])
    assert any(
        not torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True)
    )
    assert not (critic.detach() == critic_before).all()
    updater.update_targets()
    assert (updater.target_update is None) == (kind == "crossq")


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_the_updater_state_resumes_the_same_next_update(reach_env, kind):
    """An updater restored from a state dict makes the update the saved one would have (TD3's
    actor delay and SAC's temperature included)."""
    torch.manual_seed(0)
    _, agent, _, first = _parts(reach_env, kind)
    batch = _batch(reach_env)
    first.update(batch.clone())
    state = first.state_dict()
    torch.manual_seed(1)
    _, agent2, _, second = _parts(reach_env, kind)
    second.load_state_dict(state)
    agent2.normalizer.load_state_dict(agent.normalizer.state_dict())  # saved beside the updater
    assert second.updates == first.updates == 1
    torch.manual_seed(2)
    a = first.update(batch.clone())
    torch.manual_seed(2)
    b = second.update(batch.clone())
    for k in a:
        torch.testing.assert_close(a[k], b[k])


def test_stochastic_kinds_sample_when_collecting_and_act_with_the_mode(reach_env):
    recipe, agent, _, _ = _parts(reach_env, "sac")
    assert isinstance(agent.actor, StochasticGoalActor)
    parts = make_exploration(agent, reach_env, recipe.exploration, torch.device("cpu"))
    # no Gaussian-plus-epsilon noise module behind a stochastic actor
    assert len(parts.exploration) == 1
    td = reach_env.reset()
    with set_exploration_type(ExplorationType.RANDOM):
        samples = torch.stack([parts.exploration(td.clone())[keys.ACTION] for _ in range(8)])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        modes = torch.stack([agent.actor(td.clone())[keys.ACTION] for _ in range(2)])
    assert samples.std(0).sum() > 0 and torch.equal(modes[0], modes[1])
    low = torch.as_tensor(reach_env.action_spec.space.low)
    high = torch.as_tensor(reach_env.action_spec.space.high)
    assert (samples >= low).all() and (samples <= high).all()


def test_a_stochastic_policy_file_loads_and_acts_the_same(reach_env, tmp_path):
    _, agent, _, _ = _parts(reach_env, "tqc")
    save_policy(agent, tmp_path / "p.pt", task="FetchReach-v4", num_cells=(32, 32))
    loaded, _ = load_policy(tmp_path / "p.pt", reach_env, "FetchReach-v4")
    assert loaded.shape == agent.shape and loaded.critic.outputs == 25
    td = reach_env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(agent.actor(td.clone())["action"], loaded.actor(td)["action"])


def test_a_policy_of_other_networks_is_refused_for_init_from(reach_env, tmp_path):
    _, agent, _, _ = _parts(reach_env, "ddpg")
    save_policy(agent, tmp_path / "p.pt", task="FetchReach-v4", num_cells=(32, 32))
    with pytest.raises(CheckpointError, match="deterministic actor.*loss.kind trains a stochastic"):
        load_policy(tmp_path / "p.pt", reach_env, "FetchReach-v4", shape=network_shape("sac"))


def test_a_deterministic_user_actor_for_sac_is_one_line(reach_env):
    with pytest.raises(ConfigError, match=r"policy.actor.*valid: \(2, 8\).*stochastic actor"):
        make_agent(reach_env, actor="user_parts:actor", shape=network_shape("sac"))
    with pytest.raises(ConfigError, match=r"policy.critic.*valid: \(2, 25\).*quantiles"):
        make_agent(reach_env, critic="user_parts:critic", shape=network_shape("tqc"))


def test_an_unknown_kind_names_the_valid_ones():
    with pytest.raises(ConfigError, match="loss.kind.*ddpg.*redq"):
        load_recipe("recipes/fetch_reach.yaml", ["loss.kind=ppo"])


def test_other_kinds_run_under_bfloat16_autocast(reach_env):
    _, _, loss, updater = _parts(reach_env, "sac", "optim.precision=bfloat16")
    assert updater.autocast is torch.bfloat16
    out = updater.update(_batch(reach_env))
    assert out["loss_actor"].dtype == torch.float32 and torch.isfinite(out["loss_value"])
    assert isinstance(TensorDict.from_module(loss), TensorDict)


def _tiny_recipe(*overrides):
    """The base recipe on FetchReach at a size that runs end to end in seconds."""
    return load_recipe(
        None,
        [
            *overrides,
            "collector.total_frames=100",
            "optim.updates_per_batch=2",
            "buffer.batch_size=8",
            "policy.num_cells=[8]",
            "evaluation.every_frames=0",
            "evaluation.train_episodes=1",
        ],
    )


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_the_rl_baseline_trains_with_other_kinds_on_instruction_embeddings(kind):
    """The end-to-end RL baseline takes loss.kind as stage 2 does: the same networks (a
    stochastic actor for SAC) on (observation, instruction embedding)."""
    from torchrl_goalmap.workflows.train import load_instructions, train_policy

    recipe = _tiny_recipe(f"loss.kind={kind}")
    result = train_policy(recipe, instructions=load_instructions(recipe), progress=False)
    assert result.env_steps == 100
    assert isinstance(result.agent.actor, StochasticGoalActor) == (kind == "sac")
    assert result.agent.actor.in_keys[1] == keys.INSTRUCTION_EMBEDDING


def test_an_exploration_schedule_scales_the_noise_and_a_constant_one_keeps_its_state(reach_env):
    """exploration.decay_frames: noise_std and random_eps fall linearly to final_scale, on the
    env steps collected; without it the noise module's state is what it always was."""
    recipe, agent, _, _ = _parts(
        reach_env, "ddpg", "exploration.decay_frames=1000", "exploration.final_scale=0.0"
    )
    parts = make_exploration(agent, reach_env, recipe.exploration, torch.device("cpu"))
    parts.sync(agent, 500)
    assert float(parts.noise.scale) == 0.5
    parts.sync(agent, 5000)
    assert float(parts.noise.scale) == 0.0
    td = reach_env.reset()
    with set_exploration_type(ExplorationType.RANDOM):
        explored = parts.exploration(td.clone())[keys.ACTION]
    torch.testing.assert_close(explored, agent.actor(td.clone())[keys.ACTION])  # no noise left
    constant, _, _, _ = _parts(reach_env, "ddpg")
    plain = make_exploration(agent, reach_env, constant.exploration, torch.device("cpu"))
    assert "scale" not in dict(plain.exploration[-1].named_buffers())


@pytest.mark.parametrize("kind", LOSS_KINDS)
def test_every_kind_discounts_its_bootstrap_by_the_steps_to_it(reach_env, kind):
    """n-step transitions (``loss.n_step``) reach every loss through TorchRL's
    ``steps_to_next_obs``: the bootstrap is discounted by γ^steps."""
    norm = ["policy.critic_norm=batch"] if kind == "crossq" else []
    _, _, loss, _ = _parts(reach_env, kind, *norm)
    batch = _batch(reach_env)

    def critic_loss(steps):
        td = batch.clone()
        if steps is not None:
            td[keys.STEPS_TO_NEXT_OBS] = torch.full((td.shape[0], 1), steps)
        torch.manual_seed(0)
        out = loss(td)
        return out, out[critic_loss_key(out)].detach()

    (_, one), (_, explicit), (_, three) = critic_loss(None), critic_loss(1), critic_loss(3)
    assert torch.equal(one, explicit)
    assert not torch.equal(one, three)
    if kind == "ddpg":  # y = r + γ^k Q′ exactly (the clip does not bind on these rewards)
        out1, out3 = critic_loss(1)[0], critic_loss(3)[0]
        reward = batch["next", keys.REWARD].squeeze(-1)
        bootstrap = (out1["target_value"] - reward) / loss.gamma
        torch.testing.assert_close(out3["target_value"], reward + loss.gamma**3 * bootstrap)


def test_redq_reads_the_steps_and_leaves_the_batch_as_it_was(reach_env):
    """REDQLoss keeps only "next", the observations and the action: the steps travel inside
    "next" to its estimator, on a copy, so the replayed batch is not changed."""
    _, _, loss, _ = _parts(reach_env, "redq")
    batch = _batch(reach_env)
    batch[keys.STEPS_TO_NEXT_OBS] = torch.full((batch.shape[0], 1), 3)
    before = set(batch.keys(True))
    loss(batch)
    assert set(batch.keys(True)) == before


@pytest.mark.parametrize("kind", ["ddpg", "redq"])
@pytest.mark.parametrize("method", ["ours", "rl"])
def test_stage_2_and_the_rl_baseline_train_on_n_step_returns(method, kind, monkeypatch):
    """``loss.n_step`` reaches both methods' buffers: HER's for stage 2, and for the baseline
    one that relabels nothing and sums the rewards it stored against g*."""
    from torchrl_goalmap.data.her import GoalHERReplayBuffer
    from torchrl_goalmap.workflows.train import load_instructions, train_policy

    recipe = _tiny_recipe("loss.n_step=3", f"loss.kind={kind}")
    steps = []
    sample = GoalHERReplayBuffer.sample

    def spy(self, *args, **kwargs):
        batch = sample(self, *args, **kwargs)
        steps.append(batch[keys.STEPS_TO_NEXT_OBS])
        return batch

    monkeypatch.setattr(GoalHERReplayBuffer, "sample", spy)
    instructions = load_instructions(recipe) if method == "rl" else None
    result = train_policy(recipe, instructions=instructions, progress=False)
    assert result.env_steps == 100
    assert steps and int(torch.cat(steps).max()) == 3


def _tqc_pair(env):
    """The library's TQC loss, TorchRL's ``TQCLoss`` on the same networks and weights, and a
    batch whose rewards are scaled so that TD differences fall on both sides of Huber's unit."""
    from torchrl.objectives import TQCLoss

    from torchrl_goalmap.objectives.off_policy import GoalTQCLoss

    _, _, ours, _ = _parts(env, "tqc")
    assert isinstance(ours, GoalTQCLoss)
    theirs = TQCLoss(
        ours.actor_network, ours.qvalue_network, num_qvalue_nets=2, top_quantiles_to_drop_per_net=2
    )
    theirs.make_value_estimator(gamma=ours.value_estimator.gamma)
    theirs.load_state_dict(ours.state_dict())
    batch = _batch(env)
    batch["next", keys.REWARD] *= 3.0
    return ours, theirs, batch


def test_tqc_critic_loss_and_gradients_are_torchrl_tqcs(reach_env):
    """``GoalTQCLoss`` computes TQC's quantile Huber loss in one pass: the same loss, TD error
    and critic gradients as TorchRL's ``TQCLoss`` on the same networks, targets drawn alike."""
    ours, theirs, batch = _tqc_pair(reach_env)
    results = []
    for loss in (ours, theirs):
        td = batch.clone()
        torch.manual_seed(0)
        value, meta = loss.qvalue_v2_loss(td)
        value.backward()
        params = loss.qvalue_network_params.values(True, True)
        grads = [p.grad.clone() for p in params if p.requires_grad]
        results.append((value.detach(), meta["td_error"], grads))
    (v1, e1, g1), (v2, e2, g2) = results
    assert torch.isfinite(v1) and v1 > 0
    torch.testing.assert_close(v1, v2)
    torch.testing.assert_close(e1, e2)
    assert len(g1) == len(g2) and all(g.abs().sum() > 0 for g in g1)
    for a, b in zip(g1, g2, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_the_quantile_huber_gradient_is_its_losss():
    """``QuantileHuber``'s hand-written backward is the derivative of its forward (float64,
    differences on both sides of Huber's unit, any upstream gradient per sample)."""
    from torchrl_goalmap.objectives.off_policy import QuantileHuber

    torch.manual_seed(0)
    quantiles = torch.randn(2, 6, 5, dtype=torch.float64, requires_grad=True)
    target = 2 * torch.randn(6, 8, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda q: QuantileHuber.apply(q, target)[0], (quantiles,))


def test_tqc_takes_torchrls_own_loss_for_a_weighted_batch(reach_env):
    """A batch with priority weights (a user's prioritised buffer) is outside the one-pass path:
    ``GoalTQCLoss`` gives TorchRL's weighted loss, not the unweighted one."""
    ours, theirs, batch = _tqc_pair(reach_env)
    values = {}
    for name, loss, weighted in (
        ("ours", ours, True),
        ("theirs", theirs, True),
        ("plain", ours, False),
    ):
        td = batch.clone()
        if weighted:
            td[loss.tensor_keys.priority_weight] = torch.linspace(0.1, 2.0, td.shape[0])
        torch.manual_seed(0)
        values[name] = loss.qvalue_v2_loss(td)[0].detach()
    torch.testing.assert_close(values["ours"], values["theirs"], rtol=0, atol=0)
    assert not torch.isclose(values["ours"], values["plain"])
