"""Hindsight experience replay on TorchRL's replay buffer: :class:`GoalHERReplayBuffer` relabels
as ``torchrl.data.HERReplayBuffer`` does, through the buffer's public API.

Two traps, both handled here:

* **Which achieved goal.** The reward of step t is computed from s_{t+1} (Fetch:
  ``r_t = −[‖achieved_goal(s_{t+1}) − goal‖ > 0.05]``). A relabelled goal must therefore be an
  achieved goal *after* a step: ``("next", "achieved_goal")``. The buffer's default,
  ``"achieved_goal"``, is the pre-step one — off by one, and it never uses the episode's final goal.
  With the ``future`` strategy the source step is drawn from [t, episode end], so the goal
  reached by step t itself (a success) can be chosen: every relabelled goal is from the present or
  the future of the same episode, never its past.
* **The episode cache.** The stock buffer keys its episode-boundary cache on the storage's private
  cursor, which once failed ("Boolean value of Tensor … ambiguous") when the storage was full.
  This buffer keys it on its number of writes and the writer's public state.

Sampling is cheaper than the stock buffer's (``benchmarks/her_sampling.py``): training stores
only the keys the loss and HER read (``stored_keys``), and the goal sources' achieved goal is
read alone, not their whole transitions.

Episodes must be stored contiguously and end in ``("next", "done")``: one env per collector
batch, or batches flattened env by env.

**n-step returns.** With ``n_step > 1`` a sampled transition looks up to n − 1 steps further
into its episode: its reward becomes ``Σ γ^i r_{t+i}``, each ``r_{t+i}`` rewarded against the
transition's (relabelled) goal, its next state the one it bootstraps from, and
``steps_to_next_obs`` says how many steps that is (TorchRL's key: its value estimators, and
:class:`~torchrl_goalmap.objectives.ddpg.GoalDDPGLoss`, discount the bootstrap by ``γ^steps``).
The look-ahead stops at the episode's end and at a terminal step. The rewards must be computed
here, after relabelling: a stored n-step sum (TorchRL's ``MultiStepTransform``) would reward
the env's goal, not the relabelled one.

**Episodes that moved their goal.** With ``motion_share > 0`` that share of each batch is drawn
from episodes in proportion to how far their achieved goal travelled (the path length of
``("next", achieved_goal)`` over the episode), a uniform step within each, and the rest
uniformly, as without it. On a task whose goal is an object (Fetch's block) the exploring policy
moves it in few episodes for a long time, and an episode in which it never moved teaches only
that every goal is where the object already stands; where the achieved goal is the agent itself
(Reach, a maze) every episode moves and the draw is close to uniform. The weights are a pure
function of the stored transitions, so a resumed run draws as the uninterrupted one.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import (
    HindsightStrategy,
    LazyTensorStorage,
    RandomSampler,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.samplers import Sampler

from torchrl_goalmap import keys


class GoalHERReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` that relabels the first ``her_ratio`` of each sampled batch
    with goals achieved later in the same episode, on TorchRL's public buffer API only.

    It relabels as ``torchrl.data.HERReplayBuffer`` does (the same sampler, the same random
    draws: a batch is bit-identical to the stock buffer's on the same storage and seed), with
    three differences. The episode ends are cached on the number of writes and the writer's
    cursor (its ``state_dict``), which stays valid once the storage is full; the goal sources'
    achieved goal is read as one column, where the stock buffer gathers every key of every
    source transition and keeps one; and the stock buffer's hooks are private, so the relabelling
    lives here, on top of the public ``sample``.

    With ``relabel_all_rewards=True`` the rewards of the transitions HER leaves alone are
    recomputed by ``reward_fn`` too, so that a training reward stricter than the env's (a tighter
    success radius) applies to the whole batch, not only to its relabelled part.

    ``terminal_reward``: for a task whose episodes end at their goal (a maze with
    ``continuing_task=False``), the reward that means "at the goal": a transition whose reward is
    recomputed is terminal exactly when it earns it, so that a relabelled goal reached ends the
    return there and the env's own goal, no longer the one asked, does not.

    ``n_step``, ``gamma``: n-step returns over the sampled transitions' episodes, discounted by
    ``gamma`` (the loss's): see the module's docstring. ``n_step=1`` samples TD(0) transitions.

    ``motion_share``: the share of each batch drawn by :class:`MotionSampler` from the episodes
    whose achieved goal moved (module docstring); 0 keeps TorchRL's uniform ``RandomSampler``.
    """

    def __init__(
        self,
        reward_fn,
        *,
        her_ratio: float = 0.8,
        strategy: str = "future",
        goal_key=keys.GOAL,
        achieved_goal_key=keys.NEXT_ACHIEVED_GOAL,
        reward_key=("next", keys.REWARD),
        end_key=("next", "done"),
        relabel_all_rewards: bool = False,
        terminal_reward: float | None = None,
        n_step: int = 1,
        gamma: float | None = None,
        motion_share: float = 0.0,
        **kwargs,
    ):
        if not 0.0 <= her_ratio <= 1.0:
            raise ValueError(f"her_ratio must be in [0, 1], got {her_ratio}")
        if n_step < 1 or (n_step > 1 and gamma is None):
            raise ValueError(f"n_step must be at least 1 (and > 1 needs gamma), got {n_step}")
        if not 0.0 <= motion_share <= 1.0:
            raise ValueError(f"motion_share must be in [0, 1], got {motion_share}")
        if motion_share > 0 and "sampler" in kwargs:
            raise ValueError("motion_share draws with its own sampler; pass one or the other")
        kwargs.setdefault(
            "sampler", MotionSampler(self, motion_share) if motion_share > 0 else RandomSampler()
        )
        super().__init__(**kwargs)
        self.reward_fn = reward_fn
        self.her_ratio = her_ratio
        self.strategy = HindsightStrategy(strategy)
        self.goal_key = goal_key
        self.next_goal_key = ("next", *_as_tuple(goal_key))
        self.achieved_goal_key = achieved_goal_key
        self.reward_key = reward_key
        self.end_key = end_key
        self.terminated_key = (*_as_tuple(end_key)[:-1], "terminated")
        self.relabel_all_rewards = relabel_all_rewards
        self.terminal_reward = terminal_reward
        self.n_step, self.gamma = n_step, gamma
        self._writes = 0
        self._ends_key: tuple | None = None
        self._ends = torch.zeros(0, dtype=torch.long)
        self._motion_key: tuple | None = None
        self._motion = torch.zeros(0, dtype=torch.float64)

    # -- writes: each one makes the episode ends stale ------------------------------------------

    def extend(self, data, *args, **kwargs):
        self._writes += 1
        return super().extend(data, *args, **kwargs)

    def add(self, data, *args, **kwargs):
        self._writes += 1
        return super().add(data, *args, **kwargs)

    def loads(self, path):
        out = super().loads(path)
        self._writes += 1
        return out

    # -- sampling ---------------------------------------------------------------------------------

    def sample(self, batch_size: int | None = None, return_info: bool = False):
        data, info = super().sample(batch_size, return_info=True)
        index = info["index"]
        index = torch.as_tensor(index[0] if isinstance(index, tuple) else index)
        relabelled = self._relabel(data, index)
        if self.relabel_all_rewards:
            with data.unlock_():
                self._set_reward(data)
        if self.n_step > 1:
            rewarded = data.shape[0] if self.relabel_all_rewards else relabelled
            with data.unlock_():
                self._look_ahead(data, index, rewarded)
        return (data, info) if return_info else data

    def episode_ends(self) -> torch.Tensor:
        """The storage index of each stored episode's last transition, sorted, on the CPU; the
        last (unfinished) episode ends at the newest transition."""
        n = len(self.storage)
        cursor = self.writer.state_dict().get("_cursor")
        key = (self._writes, n, cursor)
        if key != self._ends_key:
            self._ends = self._find_episode_ends(n, cursor)
            self._ends_key = key
        return self._ends

    def episode_firsts(self, ends: torch.Tensor) -> torch.Tensor:
        """The storage index of each episode's first transition, for ``episode_ends()``."""
        return torch.cat([ends.new_zeros(min(len(ends), 1)), ends[:-1] + 1])

    def episode_motion(self) -> torch.Tensor:
        """How far each stored episode's achieved goal travelled (the path length of
        ``achieved_goal_key`` over its transitions), float64, aligned with ``episode_ends()``."""
        ends = self.episode_ends()
        if self._motion_key != self._ends_key:
            n = len(self.storage)
            goal = self.storage[:].get(self.achieved_goal_key).reshape(n, -1).to("cpu")
            step = torch.zeros(n, dtype=torch.float64)
            if n > 1:
                step[1:] = (goal[1:] - goal[:-1]).double().norm(dim=-1)
            travelled = step.cumsum(0)
            # the step into an episode's first transition crosses from the one before: left out
            self._motion = travelled[ends] - travelled[self.episode_firsts(ends)]
            self._motion_key = self._ends_key
        return self._motion

    def _find_episode_ends(self, n: int, cursor) -> torch.Tensor:
        if n == 0:
            return torch.zeros(0, dtype=torch.long)
        stored = self.storage[:]
        flags = [
            f
            for f in (stored.get(self.end_key, None), stored.get(self.terminated_key, None))
            if f is not None
        ]
        if not flags:
            raise KeyError(
                f"the replay buffer holds neither {self.end_key!r} nor {self.terminated_key!r}: "
                f"HER finds its episodes by them"
            )
        boundary = flags[0].bool() if len(flags) == 1 else flags[0].bool() | flags[1].bool()
        ends = boundary.to("cpu").reshape(-1)[:n].nonzero(as_tuple=True)[0]
        full = n == self.storage.max_size and self._writes > 0
        # the newest transition closes the episode being written: once the storage has wrapped
        # it sits just before the writer's cursor, else at the end of the storage
        newest = (int(cursor) - 1) % n if full and cursor is not None else n - 1
        if newest not in ends.tolist():
            ends = torch.sort(torch.cat([ends, ends.new_tensor([newest])])).values
        return ends

    def _relabel(self, data: TensorDictBase, index: torch.Tensor) -> int:
        """Gives the first ``her_ratio`` of a sampled batch HER goals and their rewards, in
        place; returns how many."""
        n_her = int(index.shape[0] * self.her_ratio)
        if n_her == 0:
            return 0
        for key, name in (
            (self.goal_key, "goal_key"),
            (self.achieved_goal_key, "achieved_goal_key"),
        ):
            if data.get(key, None) is None:
                raise KeyError(f"the replay buffer holds no {key!r} ({name}); HER relabels with it")
        ends = self.episode_ends()
        if len(ends) == 0:
            return 0
        steps = index[:n_her].to(ends.device)
        goals = self.storage[:].get(self.achieved_goal_key)[self._goal_sources(steps, ends)]
        relabelled = data[:n_her]
        with data.unlock_():
            relabelled.set_(self.goal_key, goals)
            if relabelled.get(self.next_goal_key, None) is not None:
                relabelled.set_(self.next_goal_key, goals)
            if not self.relabel_all_rewards:  # else sample() recomputes the whole batch's
                self._set_reward(relabelled)
        return n_her

    def _look_ahead(self, data: TensorDictBase, steps: torch.Tensor, rewarded: int) -> None:
        """Turns a sampled batch's transitions into n-step ones, in place: the reward summed
        over up to ``n_step`` steps of the episode, the next state the last one reached, and
        ``steps_to_next_obs``. The first ``rewarded`` transitions' later rewards are computed
        against their goal (relabelled, or a reward stricter than the env's), the others' are
        the stored ones."""
        reward = data.get(self.reward_key)
        n, dev = reward.shape[0], reward.device
        ends = self.episode_ends().to(dev)
        steps = steps.to(dev)
        last = ends[torch.searchsorted(ends, steps).clamp(max=len(ends) - 1)]
        stored = self.storage[:]
        terminated = data.get(self.terminated_key, None)
        alive = (
            torch.ones(n, dtype=torch.bool, device=dev)
            if terminated is None
            else ~terminated.reshape(n).bool()
        )
        total = reward.reshape(n).float().clone()
        recompute = torch.arange(n, device=dev) < rewarded
        discount = torch.full((n,), float(self.gamma), device=dev)  # γ^i of the next reward
        at, taken = steps.clone(), torch.ones(n, dtype=torch.long, device=dev)
        for _ in range(self.n_step - 1):
            more = alive & (at < last)
            if not bool(more.any()):
                break
            at = torch.where(more, at + 1, at)
            r, term = self._reward_at(stored, at, data, recompute)
            total += torch.where(more, discount * r, 0.0)
            discount = torch.where(more, discount * self.gamma, discount)
            taken += more.long()
            alive &= ~(more & term)
        following = stored.get("next")[at]
        own = {_as_tuple(k)[-1] for k in (self.reward_key, self.end_key, self.terminated_key)}
        for key in data.get("next").keys(True, True):
            name = _as_tuple(key)
            if ("next", *name) != self.next_goal_key and name[-1] not in own | {"truncated"}:
                data.set_(("next", *name), following.get(name))
        data.set_(self.reward_key, total.reshape(reward.shape).to(reward.dtype))
        if terminated is not None:
            data.set_(self.terminated_key, (~alive).reshape(terminated.shape))
        if data.get(self.end_key, None) is not None:
            done = stored.get(self.end_key)[at].reshape(n) | ~alive
            data.set_(self.end_key, done.reshape(data.get(self.end_key).shape))
        data.set(keys.STEPS_TO_NEXT_OBS, taken.reshape(reward.shape))

    def _reward_at(self, stored, at, data, recompute):
        """The reward and terminated flag of the transitions at storage indices ``at``: computed
        against ``data``'s goals where ``recompute``, else as stored; each of shape ``(n,)``."""
        n = at.shape[0]
        reward = stored.get(self.reward_key)[at].reshape(n).float()
        flags = stored.get(self.terminated_key, None)
        term = (
            torch.zeros(n, dtype=torch.bool, device=at.device)
            if flags is None
            else flags[at].reshape(n).bool()
        )
        if bool(recompute.any()):
            ahead = TensorDict(
                {
                    self.goal_key: data.get(self.goal_key),
                    self.achieved_goal_key: stored.get(self.achieved_goal_key)[at],
                },
                batch_size=[n],
            )
            computed = self.reward_fn(ahead).reshape(n).float()
            reward = torch.where(recompute, computed, reward)
            if self.terminal_reward is not None:
                term = torch.where(recompute, computed == self.terminal_reward, term)
        return reward, term

    def _goal_sources(self, steps: torch.Tensor, ends: torch.Tensor) -> torch.Tensor:
        """For each sampled step, the storage index whose achieved goal becomes its goal."""
        n = steps.shape[0]
        if self.strategy == HindsightStrategy.RANDOM:
            return torch.randint(len(self.storage), (n,))
        at = torch.searchsorted(ends, steps).clamp(max=len(ends) - 1)
        last = ends[at]
        if self.strategy == HindsightStrategy.FINAL:
            return last.clone()
        if self.strategy == HindsightStrategy.FUTURE:
            # uniform over [step, episode end]: the step's own reached goal (a success) included
            span = (last - steps).clamp(min=0).float()
            return steps + (torch.rand(n) * (span + 1)).long().clamp(max=span.long())
        first = self.episode_firsts(ends)[at]
        return first + (torch.rand(n) * (last - first + 1).float()).long()

    def _set_reward(self, data: TensorDictBase) -> None:
        reward = self.reward_fn(data)
        data.set_(self.reward_key, reward.to(data.get(self.reward_key).dtype))
        if self.terminal_reward is not None:
            terminated = self.terminated_key
            data.set_(
                terminated, (reward == self.terminal_reward).reshape(data.get(terminated).shape)
            )


class MotionSampler(Sampler):
    """TorchRL's sampler interface over a :class:`GoalHERReplayBuffer`'s episodes: each draw
    is, with probability ``share``, a uniform step of an episode chosen in proportion to how far
    its achieved goal travelled (:meth:`GoalHERReplayBuffer.episode_motion`), else a uniform
    transition. Until some episode has moved its goal every draw is uniform. Stateless: the
    weights are recomputed from the stored transitions, the draws come from torch's generator."""

    def __init__(self, buffer: GoalHERReplayBuffer, share: float):
        self.buffer, self.share = buffer, share

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        n = len(storage)
        if n == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        index = torch.randint(n, (batch_size,))
        motion = self.buffer.episode_motion()
        if bool((motion > 0).any()):
            chosen = (torch.rand(batch_size) < self.share).nonzero(as_tuple=True)[0]
            if len(chosen):
                ends = self.buffer.episode_ends()
                episode = torch.multinomial(motion, len(chosen), replacement=True)
                first, last = self.buffer.episode_firsts(ends)[episode], ends[episode]
                span = last - first + 1
                index[chosen] = first + (torch.rand(len(chosen)) * span).long().clamp(max=span - 1)
        return index, {}

    def _empty(self):
        pass

    def dumps(self, path):
        pass

    def loads(self, path):
        pass

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        pass


def _as_tuple(key) -> tuple:
    return key if isinstance(key, tuple) else (key,)


def stored_keys(batch: TensorDictBase, loss_keys, buffer: GoalHERReplayBuffer) -> list:
    """The keys of a collected ``batch`` that ``buffer`` needs: what the loss reads (its
    ``in_keys``) and what HER relabels and finds episode ends with (the buffer's own keys). The
    rest (the pre-step achieved goal, success and ``is_init`` flags, truncation, collector ids:
    half the leaves) would be gathered at every sample only to be dropped."""
    her = [
        buffer.goal_key,
        buffer.next_goal_key,
        buffer.achieved_goal_key,
        buffer.reward_key,
        buffer.end_key,
        buffer.terminated_key,
    ]
    wanted = [k[0] if isinstance(k, tuple) and len(k) == 1 else k for k in (*her, *loss_keys)]
    present = set(batch.keys(True, True))
    return [k for k in dict.fromkeys(wanted) if k in present]


class SparseGoalReward:
    """The Fetch reward as a pure function of a (relabelled) transition: ``−[d > threshold]``.

    ``d = ‖("next", achieved_goal) − goal‖``. Returns shape ``(n, 1)``.
    """

    def __init__(
        self, threshold: float = 0.05, goal_key=keys.GOAL, achieved_goal_key=keys.NEXT_ACHIEVED_GOAL
    ):
        self.threshold, self.goal_key, self.achieved_goal_key = (
            threshold,
            goal_key,
            achieved_goal_key,
        )

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        d = (td.get(self.achieved_goal_key) - td.get(self.goal_key)).norm(dim=-1, keepdim=True)
        return -(d > self.threshold).float()


class EnvGoalReward:
    """The task's own reward as a function of a (relabelled) transition: its env's
    ``compute_reward(achieved, desired, info)`` on the whole batch at once (gymnasium-robotics'
    goal envs vectorise it over a leading axis). Returns shape ``(n, 1)``, float32."""

    def __init__(
        self,
        compute_reward,
        goal_key=keys.GOAL,
        achieved_goal_key=keys.NEXT_ACHIEVED_GOAL,
    ):
        self.compute_reward, self.goal_key, self.achieved_goal_key = (
            compute_reward,
            goal_key,
            achieved_goal_key,
        )

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        achieved = td.get(self.achieved_goal_key)
        desired = td.get(self.goal_key)
        reward = self.compute_reward(
            achieved.detach().cpu().double().numpy(), desired.detach().cpu().double().numpy()
        )
        return torch.as_tensor(reward, dtype=torch.float32, device=achieved.device).reshape(-1, 1)


def make_her_buffer(
    capacity: int,
    batch_size: int,
    *,
    her_ratio: float = 0.8,
    strategy: str = "future",
    reward_threshold: float | None = None,
    reward_fn=None,
    terminal_reward: float | None = None,
    n_step: int = 1,
    gamma: float | None = None,
    motion_share: float = 0.0,
    device: torch.device | str = "cpu",
) -> GoalHERReplayBuffer:
    """A HER buffer over the glossary's keys. ``her_ratio=0`` turns relabelling off.

    ``reward_fn``: the reward of a relabelled transition (:class:`EnvGoalReward`: the env's
    own); the transitions HER leaves alone keep the env's. Else ``reward_threshold``: the
    success radius of a sparse reward ``−[d > radius]`` given to every sampled transition
    (a radius tighter than the env's trains a more precise policy); ``None``: radius 0.05 m on
    the relabelled ones only (Fetch's own). ``terminal_reward``, ``n_step``, ``gamma``,
    ``motion_share``: see :class:`GoalHERReplayBuffer`.
    """
    strict = reward_fn is None and reward_threshold is not None
    if reward_fn is None:
        reward_fn = SparseGoalReward(reward_threshold) if strict else SparseGoalReward()
    return GoalHERReplayBuffer(
        reward_fn=reward_fn,
        relabel_all_rewards=strict,
        terminal_reward=terminal_reward,
        n_step=n_step,
        gamma=gamma,
        motion_share=motion_share,
        her_ratio=her_ratio,
        strategy=strategy,
        goal_key=keys.GOAL,
        achieved_goal_key=keys.NEXT_ACHIEVED_GOAL,
        storage=LazyTensorStorage(capacity, device=device),
        batch_size=batch_size,
    )


def make_plain_buffer(
    capacity: int, batch_size: int, device: torch.device | str = "cpu"
) -> TensorDictReplayBuffer:
    """A uniform replay buffer with nothing relabelled: the end-to-end RL baseline's (no goal
    input, so no hindsight)."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device), batch_size=batch_size
    )
