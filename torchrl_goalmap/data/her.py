"""Hindsight experience replay wiring around ``torchrl.data.HERReplayBuffer``.

Two traps, both handled here:

* **Which achieved goal.** The reward of step t is computed from s_{t+1} (Fetch:
  ``r_t = −[‖achieved_goal(s_{t+1}) − goal‖ > 0.05]``). A relabelled goal must therefore be an
  achieved goal *after* a step: ``("next", "achieved_goal")``. The buffer's default,
  ``"achieved_goal"``, is the pre-step one — off by one, and it never uses the episode's final goal.
  With the ``future`` strategy the source step is drawn from [t, episode end], so the goal
  reached by step t itself (a success) can be chosen: every relabelled goal is from the present or
  the future of the same episode, never its past.
* **The episode cache.** The stock buffer keys its episode-boundary cache on the writer's cursor
  tensor, which fails ("Boolean value of Tensor … ambiguous") once the storage is full. This
  subclass keys it on the number of writes instead.

Sampling is cheaper than the stock buffer's (``benchmarks/her_sampling.py``): training stores
only the keys the loss and HER read (``stored_keys``), and the goal sources' achieved goal is
read alone, not their whole transitions.

Episodes must be stored contiguously and end in ``("next", "done")``: one env per collector
batch, or batches flattened env by env.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import HERReplayBuffer, LazyTensorStorage, TensorDictReplayBuffer

from torchrl_goalmap import keys


class GoalHERReplayBuffer(HERReplayBuffer):
    """``HERReplayBuffer`` whose episode cache is keyed on an integer write count.

    With ``relabel_all_rewards=True`` the rewards of the transitions HER leaves alone are
    recomputed by ``reward_fn`` too, so that a training reward stricter than the env's (a tighter
    success radius) applies to the whole batch, not only to its relabelled part.

    ``terminal_reward``: for a task whose episodes end at their goal (a maze with
    ``continuing_task=False``), the reward that means "at the goal": a transition whose reward is
    recomputed is terminal exactly when it earns it, so that a relabelled goal reached ends the
    return there and the env's own goal, no longer the one asked, does not.
    """

    def __init__(
        self,
        *args,
        relabel_all_rewards: bool = False,
        terminal_reward: float | None = None,
        **kwargs,
    ):
        super().__init__(*args, **kwargs)
        self._writes = 0
        self.relabel_all_rewards = relabel_all_rewards
        self.terminal_reward = terminal_reward

    def _sample(self, batch_size):
        # TorchRL's relabelling (its episode cache, goal-source draw and reward_fn), except that
        # the goal sources' achieved goal is read as one column, where the stock buffer gathers
        # every key of every source transition and keeps one.
        data, info = super(HERReplayBuffer, self)._sample(batch_size)
        self._relabel(data, info["index"])
        if self.relabel_all_rewards:
            with data.unlock_():
                self._set_reward(data)
        return data, info

    def _set_reward(self, data: TensorDictBase) -> None:
        reward = self.reward_fn(data)
        data.set_(self.reward_key, reward.to(data.get(self.reward_key).dtype))
        if self.terminal_reward is not None:
            terminated = self._terminated_key()
            data.set_(
                terminated, (reward == self.terminal_reward).reshape(data.get(terminated).shape)
            )

    def _relabel(self, data: TensorDictBase, index) -> None:
        """Gives the first ``her_ratio`` of a sampled batch HER goals and their rewards, in place."""
        self._validate_storage_keys()
        index = torch.as_tensor(index[0] if isinstance(index, tuple) else index)
        n_her = int(index.shape[0] * self.her_ratio)
        ends = self._get_episode_ends(self._storage)
        if n_her == 0 or len(ends) == 0:
            return
        steps = index[:n_her]
        starts, stops = self._get_episode_range(steps, ends)
        goals = self._achieved_goals(
            self._sample_goal_indices(steps, starts, stops, len(self._storage))
        )
        relabelled = data[:n_her]
        with data.unlock_():
            relabelled.set_(self.goal_key, goals)
            if relabelled.get(self._next_key(self.goal_key), None) is not None:
                relabelled.set_(self._next_key(self.goal_key), goals)
            if not self.relabel_all_rewards:  # else _sample recomputes the whole batch's
                self._set_reward(relabelled)

    def _achieved_goals(self, index: torch.Tensor) -> torch.Tensor:
        columns = getattr(self._storage, "_storage", None)  # a tensor storage's TensorDict
        if isinstance(columns, TensorDictBase):
            return columns.get(self.achieved_goal_key)[index]
        return self._storage.get(index).get(self.achieved_goal_key)

    def extend(self, data, *args, **kwargs):
        self._writes += 1
        return super().extend(data, *args, **kwargs)

    def add(self, data, *args, **kwargs):
        self._writes += 1
        return super().add(data, *args, **kwargs)

    def loads(self, path):
        out = super().loads(path)
        self._writes += 1  # a loaded storage invalidates the episode cache
        return out

    def _storage_cache_key(self, storage) -> tuple:
        return (self._writes, len(storage))


def stored_keys(batch: TensorDictBase, loss_keys, buffer: HERReplayBuffer) -> list:
    """The keys of a collected ``batch`` that ``buffer`` needs: what the loss reads (its
    ``in_keys``) and what HER relabels and finds episode ends with (the buffer's own keys). The
    rest (the pre-step achieved goal, success and ``is_init`` flags, truncation, collector ids:
    half the leaves) would be gathered at every sample only to be dropped."""
    her = [
        buffer.goal_key,
        buffer._next_key(buffer.goal_key),
        buffer.achieved_goal_key,
        buffer.reward_key,
        buffer.end_key,
        buffer._terminated_key(),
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
    device: torch.device | str = "cpu",
) -> GoalHERReplayBuffer:
    """A HER buffer over the glossary's keys. ``her_ratio=0`` turns relabelling off.

    ``reward_fn``: the reward of a relabelled transition (:class:`EnvGoalReward`: the env's
    own); the transitions HER leaves alone keep the env's. Else ``reward_threshold``: the
    success radius of a sparse reward ``−[d > radius]`` given to every sampled transition
    (a radius tighter than the env's trains a more precise policy); ``None``: radius 0.05 m on
    the relabelled ones only (Fetch's own). ``terminal_reward``: see :class:`GoalHERReplayBuffer`.
    """
    strict = reward_fn is None and reward_threshold is not None
    if reward_fn is None:
        reward_fn = SparseGoalReward(reward_threshold) if strict else SparseGoalReward()
    return GoalHERReplayBuffer(
        reward_fn=reward_fn,
        relabel_all_rewards=strict,
        terminal_reward=terminal_reward,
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
