"""HER relabelling: goals from the same episode, the present or future, post-step achieved goals.

Fixture: achieved_goal before step t is [ep, t, 0] and after it [ep, t + 1, 0], so a pre-step
relabel (the stock default) and a post-step one can be told apart.
"""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import HERReplayBuffer

from torchrl_goalmap import keys
from torchrl_goalmap.data.her import make_her_buffer

T = 5


def _episode(ep: int) -> TensorDict:
    t = torch.arange(T, dtype=torch.float32)
    ag = torch.stack([torch.full((T,), float(ep)), t, torch.zeros(T)], -1)
    done = (t == T - 1).unsqueeze(-1)
    return TensorDict(
        {
            keys.OBSERVATION: torch.randn(T, 4),
            keys.ACHIEVED_GOAL: ag,
            keys.GOAL: torch.full((T, 3), 100.0 + ep),
            keys.ACTION: torch.zeros(T, 2),
            "ep": torch.full((T,), ep),
            "t": t.long(),
            keys.NEXT: {
                keys.OBSERVATION: torch.randn(T, 4),
                keys.ACHIEVED_GOAL: ag + torch.tensor([0.0, 1.0, 0.0]),
                keys.GOAL: torch.full((T, 3), 100.0 + ep),
                # An impossible env reward: shows which rewards were recomputed.
                keys.REWARD: torch.full((T, 1), -7.0),
                keys.DONE: done,
                "terminated": torch.zeros(T, 1, dtype=torch.bool),
            },
        },
        batch_size=[T],
    )


def _filled(capacity=100, episodes=4, **kw):
    rb = make_her_buffer(capacity, 512, **kw)
    for ep in range(episodes):
        rb.extend(_episode(ep))
    return rb


def test_relabelled_goals_are_future_post_step_goals_of_the_same_episode():
    rb = _filled(her_ratio=1.0, reward_threshold=None)
    batch = rb.sample()
    goal, ep, t = batch[keys.GOAL], batch["ep"], batch["t"]
    assert torch.all(goal[:, 0] == ep), "goal from another episode"
    # post-step goals of steps t..T-1 are [ep, t+1 .. T, 0]: never the past, never pre-step
    assert torch.all(goal[:, 1] >= t + 1), "goal from the past or a pre-step achieved goal"
    assert torch.all(goal[:, 1] <= T)
    assert (goal[:, 1] == T).any(), "the episode's final achieved goal must be reachable"
    assert torch.equal(batch[keys.NEXT, keys.GOAL], goal)
    expected = -((goal[:, 1] != t + 1).float()).unsqueeze(-1)
    assert torch.equal(batch[keys.NEXT, keys.REWARD], expected)


def test_only_relabelled_rewards_are_recomputed():
    rb = _filled(her_ratio=0.5, reward_threshold=None)
    batch = rb.sample()
    relabelled = batch[keys.GOAL][:, 0] < 100
    assert 0 < relabelled.sum() < len(batch)
    rewards = batch[keys.NEXT, keys.REWARD].squeeze(-1)
    assert torch.all(rewards[~relabelled] == -7.0)
    assert torch.all(rewards[relabelled] != -7.0)


def test_strict_training_reward_applies_to_the_whole_batch():
    rb = _filled(her_ratio=0.5, reward_threshold=0.02)
    rewards = rb.sample()[keys.NEXT, keys.REWARD]
    assert torch.all((rewards == 0) | (rewards == -1))


def test_sampling_after_the_storage_wraps_around():
    rb = _filled(capacity=2 * T, episodes=5, her_ratio=1.0, reward_threshold=None)
    for ep in (5, 6):  # the stock buffer fails here ("Boolean value of Tensor ... ambiguous")
        batch = rb.sample()
        rb.extend(_episode(ep))
    assert torch.all(batch[keys.GOAL][:, 0] == batch["ep"])


def test_no_relabelling_without_her():
    batch = _filled(her_ratio=0.0, reward_threshold=None).sample()
    assert torch.all(batch[keys.GOAL][:, 0] >= 100)


@pytest.mark.parametrize("strategy", ["future", "final", "episode", "random"])
@pytest.mark.parametrize(
    "fill", [dict(episodes=4), dict(capacity=2 * T + 2, episodes=5), dict(episodes=3, partial=2)]
)
def test_relabelling_matches_the_stock_buffer_draw_for_draw(strategy, fill):
    """The library's own relabelling on public calls changes the cost, not the batch: same
    seed, same batch as ``HERReplayBuffer`` filled alike (wrapped around, and with an unfinished
    last episode, too)."""
    from torchrl.data import LazyTensorStorage

    from torchrl_goalmap.data.her import SparseGoalReward

    fill = dict(fill)
    partial = fill.pop("partial", 0)
    capacity = fill.get("capacity", 100)
    ours = make_her_buffer(capacity, 512, her_ratio=0.8, reward_threshold=None, strategy=strategy)
    stock = HERReplayBuffer(
        reward_fn=SparseGoalReward(),
        her_ratio=0.8,
        strategy=strategy,
        goal_key=keys.GOAL,
        achieved_goal_key=keys.NEXT_ACHIEVED_GOAL,
        storage=LazyTensorStorage(capacity),
        batch_size=512,
    )
    episodes = [_episode(ep) for ep in range(fill["episodes"])]
    episodes += [_episode(9)[:partial]] if partial else []
    for rb in (ours, stock):
        for episode in episodes:
            rb.extend(episode)
    torch.manual_seed(0)
    a = ours.sample()
    torch.manual_seed(0)
    b = stock.sample()
    assert (a == b).all()
    assert (a[keys.GOAL][:, 0] < 100).any(), "nothing was relabelled"


def test_a_buffer_with_no_episode_flags_says_which_keys_it_needs():
    rb = make_her_buffer(100, 8)
    data = _episode(0)
    del data[keys.NEXT, keys.DONE]
    del data[keys.NEXT, "terminated"]
    rb.extend(data)
    with pytest.raises(KeyError, match="done"):
        rb.sample()


def test_stored_keys_are_what_the_loss_and_her_read():
    from torchrl_goalmap.data.her import stored_keys
    from torchrl_goalmap.envs import make_env
    from torchrl_goalmap.modules.agent import make_agent
    from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss

    env = make_env("FetchReach-v4", seed=0)
    agent = make_agent(env, (16,))
    loss = GoalDDPGLoss(agent.actor, agent.critic)
    batch = env.rollout(100, break_when_any_done=False)
    rb = make_her_buffer(1000, 64)
    keep = stored_keys(batch, loss.in_keys, rb)
    assert keys.ACHIEVED_GOAL not in keep and keys.SUCCESS not in keep and keys.IS_INIT not in keep
    assert keys.NEXT_ACHIEVED_GOAL in keep and (keys.NEXT, keys.DONE) in keep
    rb.extend(batch.select(*keep))
    sample = rb.sample()
    assert set(sample.keys(True, True)) - {"index"} == set(keep)
    out = loss(sample)  # everything the loss reads is there
    assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_value"])


# -- n-step returns ---------------------------------------------------------------------------

GAMMA = 0.5


def test_n_step_sums_rewards_against_the_relabelled_goal_and_bootstraps_further_on():
    rb = _filled(her_ratio=1.0, reward_threshold=None, n_step=3, gamma=GAMMA)
    batch = rb.sample()
    t, goal = batch["t"], batch[keys.GOAL]
    steps = batch[keys.STEPS_TO_NEXT_OBS].squeeze(-1)
    # up to 3 steps, cut at the episode's last transition (t = T - 1)
    assert torch.equal(steps, torch.clamp(T - t, max=3))
    # the step t + i reaches [ep, t + i + 1, 0]: reward 0 there iff that is the goal
    expected = torch.zeros(len(t))
    for i in range(3):
        reached = (goal[:, 1] == t + i + 1).float()
        expected += torch.where(i < steps, GAMMA**i * (reached - 1.0), 0.0)
    assert torch.allclose(batch[keys.NEXT, keys.REWARD].squeeze(-1), expected)
    # the next state is the bootstrap's: the post-step state of step t + steps - 1
    assert torch.equal(batch[keys.NEXT, keys.ACHIEVED_GOAL][:, 1], t + steps)
    assert torch.equal(batch[keys.NEXT, keys.GOAL], goal), "the relabelled goal is kept"
    assert torch.equal(batch[keys.NEXT, keys.DONE].squeeze(-1), t + steps == T)


def test_n_step_keeps_the_stored_rewards_it_does_not_recompute():
    rb = _filled(her_ratio=0.0, reward_threshold=None, n_step=2, gamma=GAMMA)
    batch = rb.sample()
    steps = batch[keys.STEPS_TO_NEXT_OBS].squeeze(-1)
    expected = torch.where(steps == 2, -7.0 * (1 + GAMMA), -7.0)
    assert torch.allclose(batch[keys.NEXT, keys.REWARD].squeeze(-1), expected)


def test_n_step_stops_at_a_terminal_step():
    # a task whose episodes end at the goal: a recomputed reward of 0 there is terminal
    rb = _filled(her_ratio=1.0, reward_threshold=None, n_step=4, gamma=GAMMA, terminal_reward=0.0)
    batch = rb.sample()
    t, goal = batch["t"], batch[keys.GOAL]
    steps = batch[keys.STEPS_TO_NEXT_OBS].squeeze(-1)
    # the goal [ep, g, 0] is reached by step g - 1: the look-ahead ends there, terminal
    reached_at = goal[:, 1].long() - 1
    assert torch.equal(steps, torch.minimum(reached_at - t + 1, torch.clamp(T - t, max=4)))
    terminated = batch[keys.NEXT, "terminated"].squeeze(-1)
    assert torch.equal(terminated, reached_at - t < 4)
    assert torch.all(batch[keys.NEXT, keys.REWARD].squeeze(-1)[terminated] > -2.0)


def test_one_step_is_the_td0_batch():
    batches = []
    for kw in ({}, {"n_step": 1, "gamma": GAMMA}):
        torch.manual_seed(0)
        batches.append(_filled(her_ratio=0.8, reward_threshold=0.02, **kw).sample())
    a, b = batches
    assert keys.STEPS_TO_NEXT_OBS not in b.keys()
    assert sorted(map(str, a.keys(True, True))) == sorted(map(str, b.keys(True, True)))
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key


def test_n_step_without_a_discount_is_refused():
    with pytest.raises(ValueError, match="n_step"):
        make_her_buffer(100, 8, n_step=3)


# -- episodes that moved their goal -----------------------------------------------------------


def _moving(ep: int, speed: float) -> TensorDict:
    """Episode ``ep`` of ``_episode`` whose achieved goal travels ``speed`` per step."""
    td = _episode(ep)
    for key in (keys.ACHIEVED_GOAL, (keys.NEXT, keys.ACHIEVED_GOAL)):
        td[key][:, 1] *= speed
    return td


def _motion_buffer(speeds, capacity=100, **kw):
    rb = make_her_buffer(capacity, 4000, her_ratio=0.0, reward_threshold=None, **kw)
    for ep, speed in enumerate(speeds):
        rb.extend(_moving(ep, speed))
    return rb


def test_motion_share_draws_episodes_in_proportion_to_how_far_their_goal_travelled():
    torch.manual_seed(0)
    # episodes 0 and 1 never move their goal; 3 travels three times as far as 2
    ep = _motion_buffer([0.0, 0.0, 1.0, 3.0], motion_share=1.0).sample()["ep"]
    assert set(ep.tolist()) == {2, 3}
    share_of_3 = (ep == 3).float().mean().item()
    assert abs(share_of_3 - 0.75) < 0.03, share_of_3
    assert torch.unique(_motion_buffer([0.0, 1.0], motion_share=1.0).sample()["t"]).numel() == T


def test_motion_share_mixes_with_uniform_draws_and_is_uniform_until_something_moves():
    torch.manual_seed(0)
    ep = _motion_buffer([0.0, 0.0, 0.0, 1.0], motion_share=0.5).sample()["ep"]
    # half the batch from episode 3, the other half uniform over all four
    assert abs((ep == 3).float().mean().item() - (0.5 + 0.5 / 4)) < 0.03
    still = _motion_buffer([0.0, 0.0], motion_share=1.0).sample()["ep"]
    assert set(still.tolist()) == {0, 1}


def test_episode_motion_is_each_episodes_own_path_after_the_storage_wraps_around():
    rb = _motion_buffer([1.0, 2.0, 3.0, 4.0, 5.0], capacity=3 * T, motion_share=0.5)
    rb.extend(_moving(5, 6.0)[:2])  # an unfinished episode overwrites part of the oldest kept
    ends = rb.episode_ends()
    stored = rb.storage[:]
    firsts, motion = rb.episode_firsts(ends).tolist(), rb.episode_motion().tolist()
    for first, last, travelled in zip(firsts, ends.tolist(), motion, strict=True):
        goal = stored[keys.NEXT, keys.ACHIEVED_GOAL][first : last + 1].double()
        assert stored["ep"][first] == stored["ep"][last], "an episode crossed another"
        assert travelled == pytest.approx((goal[1:] - goal[:-1]).norm(dim=-1).sum().item())
    assert sorted(rb.sample()["ep"].unique().tolist()) == [2, 3, 4, 5]


def test_a_reloaded_motion_buffer_draws_as_the_original():
    from torchrl_goalmap.data.buffer_io import buffer_state, load_buffer_state

    rb = _motion_buffer([0.0, 1.0, 2.0], motion_share=0.7, n_step=2, gamma=GAMMA)
    again = make_her_buffer(
        100, 4000, her_ratio=0.0, reward_threshold=None, motion_share=0.7, n_step=2, gamma=GAMMA
    )
    load_buffer_state(again, buffer_state(rb))
    batches = []
    for buffer in (rb, again):
        torch.manual_seed(3)
        batches.append(buffer.sample())
    for key in batches[0].keys(True, True):
        assert torch.equal(batches[0][key], batches[1][key]), key


def test_motion_share_outside_zero_to_one_is_refused():
    with pytest.raises(ValueError, match="motion_share"):
        make_her_buffer(100, 8, motion_share=1.5)
