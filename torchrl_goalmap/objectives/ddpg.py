"""DDPG as the HER paper runs it, on top of ``torchrl.objectives.DDPGLoss``.

TorchRL's ``DDPGLoss`` gives the critic loss (TD(0) against target networks), the actor loss
−Q(s, π(s)), and the parameter and target-parameter bookkeeping that ``SoftUpdate`` steps. The
HER paper adds two things this subclass adds:

* the TD target is clipped to [r_min/(1−γ), r_max/(1−γ)] — [−1/(1−γ), 0] for Fetch's rewards
  in {−1, 0}, [0, 1/(1−γ)] for a maze's {0, 1}: no return lies outside, and the clip stops early
  over-estimation from feeding on itself;
* an L2 penalty on the actions (scaled to [-1, 1]), coefficient 1.0, in the actor loss.

The losses themselves are :func:`ddpg_loss`, a pure function of the four networks (as
functions of the normalised state) and the batch's tensors, with two named halves,
:func:`critic_loss` and :func:`actor_loss`. ``GoalDDPGLoss.forward`` calls it on this package's
actor and critic: each state normalised once for both networks, the target networks run with
the target parameters swapped in (``to_module``, as ``DDPGLoss`` does). That skips
``DDPGLoss.forward``'s TensorDict selections and copies, which move the FetchPush recipe's
training env steps/s by more than the library's 2 % line (``benchmarks/training_speed.py``;
figures in benchmarks/README.md). Other networks — a user's own actor for a new action space —
take ``DDPGLoss.forward`` itself, with the same clip and penalty.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import DDPGLoss
from torchrl.objectives.value import TD0Estimator

from torchrl_goalmap.modules.actor import _ActorNet
from torchrl_goalmap.modules.critic import _CriticNet

Tensor = torch.Tensor


class LossTerms(NamedTuple):
    """What the loss returns; the last three are detached, values and targets of shape ``(...,)``."""

    loss_actor: Tensor
    loss_value: Tensor
    pred_value: Tensor
    target_value: Tensor
    action_l2: Tensor


LOSS_TERMS = LossTerms._fields


class Networks(NamedTuple):
    """The four networks :func:`ddpg_loss` reads, as functions of the normalised state ``x``.

    ``frozen_critic`` is the critic with its parameters out of the graph: the actor half uses
    the critic, it does not train it."""

    actor: Callable[[Tensor], Tensor]
    critic: Callable[[Tensor, Tensor], Tensor]
    frozen_critic: Callable[[Tensor, Tensor], Tensor]
    target_actor: Callable[[Tensor], Tensor]
    target_critic: Callable[[Tensor, Tensor], Tensor]


class Transitions(NamedTuple):
    """A batch as :func:`ddpg_loss` reads it: normalised states ``x`` and ``next_x``, the action
    taken, and the next step's reward and terminated flag."""

    x: Tensor
    action: Tensor
    next_x: Tensor
    reward: Tensor
    terminated: Tensor


def critic_loss(
    nets: Networks, batch: Transitions, *, gamma: float, clip: tuple[float, float]
) -> tuple[Tensor, Tensor, Tensor]:
    """``mean((Q(x, a) − y)²)`` with ``y = clip(r + γ (1 − terminated) Q′(x′, π′(x′)))``;
    also the prediction and the target, shaped ``(..., 1)``."""
    with torch.no_grad():
        next_q = nets.target_critic(batch.next_x, nets.target_actor(batch.next_x))
        reward = batch.reward.reshape(next_q.shape)
        terminated = batch.terminated.reshape(next_q.shape)
        target = (reward + gamma * next_q.masked_fill(terminated, 0.0)).clamp(*clip)
    pred = nets.critic(batch.x, batch.action)
    return (pred - target).pow(2).mean(), pred, target


def actor_loss(
    nets: Networks, x: Tensor, *, action_l2: float, action_scale: Tensor
) -> tuple[Tensor, Tensor]:
    """``−mean(Q(x, π(x))) + action_l2 · mean((π(x) / a_max)²)``, and the penalty term."""
    pi = nets.actor(x)
    l2 = (pi / action_scale).pow(2).mean()
    return -nets.frozen_critic(x, pi).mean() + action_l2 * l2, l2


def ddpg_loss(
    nets: Networks,
    batch: Transitions,
    *,
    gamma: float,
    clip: tuple[float, float],
    action_l2: float,
    action_scale: Tensor,
) -> LossTerms:
    """Both halves of the DDPG loss on one batch of normalised states."""
    loss_value, pred, target = critic_loss(nets, batch, gamma=gamma, clip=clip)
    loss_actor, l2 = actor_loss(nets, batch.x, action_l2=action_l2, action_scale=action_scale)
    return LossTerms(
        loss_actor, loss_value, pred.detach().squeeze(-1), target.squeeze(-1), l2.detach()
    )


class ClippedTD0Estimator(TD0Estimator):
    """TD(0) target ``r + γ (1 − terminated) Q′(s′, π′(s′))`` clipped to ``[clip_min, clip_max]``."""

    def __init__(self, *, clip_min: float, clip_max: float, **kwargs):
        super().__init__(**kwargs)
        self.clip_min, self.clip_max = clip_min, clip_max

    def value_estimate(self, tensordict: TensorDictBase, *args, **kwargs) -> torch.Tensor:
        return (
            super().value_estimate(tensordict, *args, **kwargs).clamp(self.clip_min, self.clip_max)
        )


class GoalDDPGLoss(DDPGLoss):
    """``DDPGLoss`` with a clipped TD target and an action L2 penalty (HER paper, App. A).

    Args:
        actor_network, value_network: as for ``DDPGLoss``.
        gamma: discount.
        action_l2: coefficient of ``mean((a / a_max)²)`` added to the actor loss.
        clip_target: clip the TD target to the returns ``reward_range`` allows.
        reward_range: ``(lowest, highest)`` reward of one step (the task's: ``GoalTask``).
        hidden_dtype: ``torch.bfloat16`` runs the networks' hidden layers under autocast in this
            loss (``precision.py``); ``None``: float32 throughout.
        **kwargs: forwarded to ``DDPGLoss`` (``delay_actor``, ``delay_value`` …).
    """

    def __init__(
        self,
        actor_network,
        value_network,
        *,
        gamma: float = 0.98,
        action_l2: float = 1.0,
        clip_target: bool = True,
        reward_range: tuple[float, float] = (-1.0, 0.0),
        hidden_dtype: torch.dtype | None = None,
        **kwargs,
    ):
        kwargs.setdefault("delay_actor", True)
        kwargs.setdefault("delay_value", True)
        super().__init__(actor_network, value_network, **kwargs)
        self.gamma, self.action_l2, self.hidden_dtype = gamma, action_l2, hidden_dtype
        low, high = reward_range
        self.clip = (
            (low / (1.0 - gamma), high / (1.0 - gamma))
            if clip_target
            else (-float("inf"), float("inf"))
        )
        self._value_estimator = ClippedTD0Estimator(
            gamma=gamma,
            value_network=self.actor_critic,
            clip_min=self.clip[0],
            clip_max=self.clip[1],
        )
        self._value_estimator.set_keys(
            value=self.tensor_keys.state_action_value,
            reward=self.tensor_keys.reward,
            done=self.tensor_keys.done,
            terminated=self.tensor_keys.terminated,
        )
        self._action_key = actor_network.out_keys[0]
        self._obs_key, self._goal_key = actor_network.in_keys[:2]
        high_t = torch.as_tensor(actor_network.action_spec.space.high, dtype=torch.float32)
        self.register_buffer("_action_max", high_t.reshape(-1).abs().clamp_min(1e-6))
        actor, critic = self.actor_network.module, self.value_network.module
        self.own_networks = (
            isinstance(actor, _ActorNet)
            and isinstance(critic, _CriticNet)
            and actor.normalizer is critic.normalizer
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Both losses (:data:`LOSS_TERMS`): :func:`ddpg_loss` on this package's networks,
        ``DDPGLoss.forward`` on others (with ``hidden_dtype``, wholly under autocast, the losses
        returned in float32)."""
        if not self.own_networks:
            h = self.hidden_dtype
            with torch.autocast(
                self._action_max.device.type, dtype=h or torch.bfloat16, enabled=h is not None
            ):
                out = super().forward(tensordict)
            return out.apply(lambda t: t.float() if t.is_floating_point() else t) if h else out
        actor, critic, h = self.actor_network.module, self.value_network.module, self.hidden_dtype
        k = self.tensor_keys
        # actor and critic share the normaliser: each state is normalised once
        x = actor.input(tensordict.get(self._obs_key), tensordict.get(self._goal_key))
        next_x = actor.input(
            tensordict.get(("next", self._obs_key)), tensordict.get(("next", self._goal_key))
        )

        def target_actor(x):
            with self.target_actor_network_params.to_module(
                self.actor_network, preserve_module_state=False
            ):
                return actor.from_input(x, h)

        def target_critic(x, a):
            with self.target_value_network_params.to_module(
                self.value_network, preserve_module_state=False
            ):
                return critic.from_input(x, a, h)

        def frozen_critic(x, a):
            with _no_grad_for(critic):
                return critic.from_input(x, a, h)

        nets = Networks(
            actor=lambda x: actor.from_input(x, h),
            critic=lambda x, a: critic.from_input(x, a, h),
            frozen_critic=frozen_critic,
            target_actor=target_actor,
            target_critic=target_critic,
        )
        batch = Transitions(
            x,
            tensordict.get(self._action_key),
            next_x,
            tensordict.get(("next", k.reward)),
            tensordict.get(("next", k.terminated)),
        )
        terms = ddpg_loss(
            nets,
            batch,
            gamma=self.gamma,
            clip=self.clip,
            action_l2=self.action_l2,
            action_scale=critic.action_scale,
        )
        return TensorDict(terms._asdict(), batch_size=[])

    def loss_actor(self, tensordict: TensorDictBase):
        """The actor half of ``DDPGLoss.forward`` (other networks): −Q(s, π(s)) plus the action
        penalty, the critic out of the graph."""
        td = tensordict.select(
            *self.actor_in_keys, *self.value_exclusive_keys, strict=False
        ).detach()
        # The networks' own parameters are the live ones (``actor_network_params`` shares their
        # storage), so no functional swap is needed for a forward with them.
        td = self.actor_network(td)
        # The critic is used, not trained, here: its parameters stop requiring grad while this
        # graph is recorded, so the backward computes no gradient for them at all. (DDPGLoss's
        # cached "detached" copies still require grad in torchrl 0.14.1: every actor backward
        # would compute and accumulate critic weight gradients that nobody reads.)
        with _no_grad_for(self.value_network):
            td = self.value_network(td)
        q = td.get(self.tensor_keys.state_action_value).squeeze(-1)
        action = td.get(self._action_key)
        l2 = (action / self._action_max).pow(2).mean()
        return -q.mean() + self.action_l2 * l2, {"action_l2": l2.detach()}


class _no_grad_for:
    """Within the block, ``module``'s parameters that require grad do not (restored on exit)."""

    def __init__(self, module: torch.nn.Module):
        self.module = module

    def __enter__(self):
        self.params = [p for p in self.module.parameters() if p.requires_grad]
        for p in self.params:
            p.requires_grad_(False)

    def __exit__(self, *exc):
        for p in self.params:
            p.requires_grad_(True)
