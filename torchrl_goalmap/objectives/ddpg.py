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
figures in benchmarks/README.md). Other ``TensorDictModule`` networks go through the same
function, called on the batch's entries as TorchRL calls them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import DDPGLoss
from torchrl.objectives.value import TD0Estimator

from torchrl_goalmap import keys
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
    taken, and the next step's reward and terminated flag. ``steps``: for n-step transitions, the
    steps from ``x`` to ``next_x`` (the bootstrap is discounted by ``γ^steps``); ``None``: one."""

    x: Tensor
    action: Tensor
    next_x: Tensor
    reward: Tensor
    terminated: Tensor
    steps: Tensor | None = None


def critic_loss(
    nets: Networks, batch: Transitions, *, gamma: float, clip: tuple[float, float]
) -> tuple[Tensor, Tensor, Tensor]:
    """``mean((Q(x, a) − y)²)`` with ``y = clip(r + γ^k (1 − terminated) Q′(x′, π′(x′)))``
    (k = ``batch.steps``, else 1); also the prediction and the target, shaped ``(..., 1)``."""
    with torch.no_grad():
        next_q = nets.target_critic(batch.next_x, nets.target_actor(batch.next_x))
        reward = batch.reward.reshape(next_q.shape)
        terminated = batch.terminated.reshape(next_q.shape)
        if batch.steps is not None:
            gamma = gamma ** batch.steps.reshape(next_q.shape).to(next_q.dtype)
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


def set_value_estimator(loss, estimator) -> None:
    """``loss.value_estimator = estimator`` through TorchRL's public setter. (A plain assignment
    of a module to an ``nn.Module`` attribute registers a submodule and never reaches the
    property's setter.)"""
    type(loss).value_estimator.fset(loss, estimator)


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

    One route computes the loss: :func:`ddpg_loss` on the four networks as functions of a
    state. On this package's actor and critic (sharing a normaliser) a state is the normalised
    (observation, goal), computed once for all four networks; on other ``TensorDictModule``
    networks it is the batch's input entries, which the networks read as TorchRL runs them.

    Args:
        actor_network, value_network: as for ``DDPGLoss``.
        gamma: discount.
        action_l2: coefficient of ``mean((a / a_max)²)`` added to the actor loss.
        clip_target: clip the TD target to the returns ``reward_range`` allows.
        reward_range: ``(lowest, highest)`` reward of one step (the task's: ``GoalTask``).
        hidden_dtype: ``torch.bfloat16`` runs the networks' hidden layers under autocast in this
            loss (``precision.py``; other networks run wholly under it, their outputs returned
            in float32); ``None``: float32 throughout.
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
        self.clip = target_clip(gamma, reward_range) if clip_target else (-_INF, _INF)
        self._action_key = actor_network.out_keys[0]
        self._obs_key, self._goal_key = actor_network.in_keys[:2]
        high_t = torch.as_tensor(actor_network.action_spec.space.high, dtype=torch.float32)
        self.register_buffer("_action_max", high_t.reshape(-1).abs().clamp_min(1e-6))
        self.register_load_state_dict_pre_hook(_drop_value_estimator)
        actor, critic = self.actor_network.module, self.value_network.module
        self.own_networks = (
            isinstance(actor, _ActorNet)
            and isinstance(critic, _CriticNet)
            and actor.normalizer is critic.normalizer
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Both losses and their diagnostics (:data:`LOSS_TERMS`), in float32."""
        k = self.tensor_keys
        nets, x, next_x = (
            self._own_networks(tensordict)
            if self.own_networks
            else self._module_networks(tensordict)
        )
        batch = Transitions(
            x,
            tensordict.get(self._action_key),
            next_x,
            tensordict.get(("next", k.reward)),
            tensordict.get(("next", k.terminated)),
            tensordict.get(keys.STEPS_TO_NEXT_OBS, None),
        )
        terms = ddpg_loss(
            nets,
            batch,
            gamma=self.gamma,
            clip=self.clip,
            action_l2=self.action_l2,
            action_scale=self._action_max,
        )
        return TensorDict(terms._asdict(), batch_size=[])

    def _targets(self, params, network, call):
        """``call`` run with ``params`` (the target copy) swapped into ``network``."""

        def run(*args):
            with params.to_module(network, preserve_module_state=False):
                return call(*args)

        return run

    def _own_networks(self, tensordict):
        """This package's networks on the normalised state, normalised once for all four."""
        actor, critic, h = self.actor_network.module, self.value_network.module, self.hidden_dtype
        x = actor.input(tensordict.get(self._obs_key), tensordict.get(self._goal_key))
        next_x = actor.input(
            tensordict.get(("next", self._obs_key)), tensordict.get(("next", self._goal_key))
        )

        def pi(x):
            return actor.from_input(x, h)

        def q(x, a):
            return critic.from_input(x, a, h)

        return self._networks(pi, q), x, next_x

    def _module_networks(self, tensordict):
        """Any ``TensorDictModule`` actor and critic, on the batch's input entries (wholly
        under autocast with ``hidden_dtype``)."""
        h, k = self.hidden_dtype, self.tensor_keys
        in_keys = list(dict.fromkeys([*self.actor_in_keys, *self.value_exclusive_keys]))
        in_keys = [key for key in in_keys if key != self._action_key]
        state = tensordict.select(*in_keys, strict=False)
        next_state = tensordict.get("next").select(*in_keys, strict=False)

        def autocast():
            device = self._action_max.device.type
            return torch.autocast(device, dtype=h or torch.bfloat16, enabled=h is not None)

        def pi(s):
            with autocast():
                return self.actor_network(s.copy()).get(self._action_key).float()

        def q(s, a):
            with autocast():
                out = self.value_network(s.copy().set(self._action_key, a))
                return out.get(k.state_action_value).float()

        return self._networks(pi, q), state, next_state

    def _networks(self, pi, q) -> Networks:
        return Networks(
            actor=pi,
            critic=q,
            frozen_critic=_frozen(self.value_network, q),
            target_actor=self._targets(self.target_actor_network_params, self.actor_network, pi),
            target_critic=self._targets(self.target_value_network_params, self.value_network, q),
        )


_INF = float("inf")


def _drop_value_estimator(module, state_dict, prefix, *args) -> None:
    """Train states written while this loss kept a clipped TorchRL value estimator hold its
    ``gamma``; the loss now computes its target itself, so the entry is dropped on loading."""
    for key in [k for k in state_dict if k.startswith(f"{prefix}_value_estimator.")]:
        del state_dict[key]


def target_clip(gamma: float, reward_range: tuple[float, float]) -> tuple[float, float]:
    """The returns one step's rewards in ``reward_range`` allow: ``[low, high] / (1 − γ)``."""
    low, high = reward_range
    return low / (1.0 - gamma), high / (1.0 - gamma)


def _frozen(module: torch.nn.Module, call):
    """``call`` with ``module``'s parameters out of the graph: the actor half uses the critic,
    it does not train it (no gradient is computed for the critic's weights at all)."""

    def run(*args):
        with _no_grad_for(module):
            return call(*args)

    return run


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
