"""DDPG as the HER paper runs it, on top of ``torchrl.objectives.DDPGLoss``.

TorchRL's ``DDPGLoss`` gives the critic loss (TD(0) against target networks) and the actor loss
−Q(s, π(s)). The HER paper adds two things this subclass adds:

* the TD target is clipped to [−1/(1−γ), 0]: with rewards in {−1, 0} no return lies outside, and
  the clip stops early over-estimation from feeding on itself;
* an L2 penalty on the (pre-bound, scaled) actions, coefficient 1.0, in the actor loss.

Use ``delay_actor=True``: the target actor picks a′ in the TD target. ``ForeachSoftUpdate`` is
TorchRL's ``SoftUpdate`` of the target networks with one multi-tensor lerp per step.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import DDPGLoss, SoftUpdate
from torchrl.objectives.value import TD0Estimator

from torchrl_goalmap.modules.actor import _ActorNet
from torchrl_goalmap.modules.critic import _CriticNet


class _Direct(NamedTuple):
    """The networks, the critic's trainable parameters and the batch keys of the direct route."""

    actor: _ActorNet
    critic: _CriticNet
    target_actor: _ActorNet
    target_critic: _CriticNet
    freeze_critic: _no_grad_for  # reusable: the critic's parameters stop requiring grad
    keys: tuple  # observation, goal, action, next observation, next goal, reward, terminated


# what GoalDDPGLoss.forward returns, in the order of GoalDDPGLoss.loss_terms
LOSS_TERMS = ("loss_actor", "loss_value", "pred_value", "target_value", "action_l2")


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
        clip_target: clip the TD target to [−1/(1−γ), 0] (rewards in {−1, 0}).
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
        hidden_dtype: torch.dtype | None = None,
        **kwargs,
    ):
        kwargs.setdefault("delay_actor", True)
        kwargs.setdefault("delay_value", True)
        super().__init__(actor_network, value_network, **kwargs)
        self.action_l2 = action_l2
        self.hidden_dtype = hidden_dtype
        low, high = (-1.0 / (1.0 - gamma), 0.0) if clip_target else (-float("inf"), float("inf"))
        self._value_estimator = ClippedTD0Estimator(
            gamma=gamma, value_network=self.actor_critic, clip_min=low, clip_max=high
        )
        self._value_estimator.set_keys(
            value=self.tensor_keys.state_action_value,
            reward=self.tensor_keys.reward,
            done=self.tensor_keys.done,
            terminated=self.tensor_keys.terminated,
        )
        action_key = actor_network.out_keys[0]
        self._action_key = action_key
        self._obs_key, self._goal_key = actor_network.in_keys[:2]
        high_t = torch.as_tensor(actor_network.action_spec.space.high, dtype=torch.float32)
        self.register_buffer("_action_max", high_t.reshape(-1).abs().clamp_min(1e-6))

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Both losses, computed on the batch's tensors with the networks' own modules.

        The same losses, gradients and target parameters as ``DDPGLoss.forward`` (which
        :meth:`reference_forward` still runs; a test holds them equal), without its per-call
        TensorDict work: selecting and copying sub-tensordicts, four functional parameter swaps,
        a value estimator that rebuilds the next-state tensordict, writing back priorities. That
        work cost about as much as the update's arithmetic on two CPU cores. Networks other
        than this package's actor and critic (a user's own module) take TorchRL's route (with
        ``hidden_dtype``, wholly under autocast, the losses returned in float32).
        """
        if not self.own_networks():  # other networks: TorchRL's route
            h = self.hidden_dtype
            with torch.autocast(
                self._action_max.device.type, dtype=h or torch.bfloat16, enabled=h is not None
            ):
                out = self.reference_forward(tensordict)
            return out.apply(lambda t: t.float() if t.is_floating_point() else t) if h else out
        return TensorDict(
            dict(zip(LOSS_TERMS, self.loss_terms(tensordict), strict=True)), batch_size=[]
        )

    def set_keys(self, **kwargs) -> None:
        """``DDPGLoss.set_keys``; the direct route then reads the new keys."""
        super().set_keys(**kwargs)
        self.__dict__.pop("_direct_route", None)

    def own_networks(self) -> bool:
        """Whether actor and critic are this package's, sharing one normaliser: the networks
        :meth:`forward` computes the losses with directly."""
        return self._direct() is not None

    def _direct(self) -> _Direct | None:
        """What the direct computation reads, gathered at the first call (the networks are
        fixed at construction, as ``DDPGLoss``'s parameters are): ``None`` for other networks.
        Gathering it per update would cost attribute lookups through ``nn.Module``."""
        direct = self.__dict__.get("_direct_route", False)
        if direct is False:
            actor, critic = self.actor_network.module, self.value_network.module
            direct = None
            if (
                isinstance(actor, _ActorNet)
                and isinstance(critic, _CriticNet)
                and actor.normalizer is critic.normalizer
            ):
                k = self.tensor_keys
                direct = _Direct(
                    actor,
                    critic,
                    *self._target_nets(),
                    _no_grad_for(self.value_network),
                    (
                        self._obs_key,
                        self._goal_key,
                        self._action_key,
                        ("next", self._obs_key),
                        ("next", self._goal_key),
                        ("next", k.reward),
                        ("next", k.terminated),
                    ),
                )
            self.__dict__["_direct_route"] = direct
        return direct

    def loss_terms(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """``(loss_actor, loss_value, pred_value, target_value, action_l2)`` of :meth:`forward`,
        as a tuple of tensors, without building a TensorDict. The last three are detached;
        values and targets have the batch's shape."""
        d = self._direct()
        if d is None:
            out = self(tensordict)
            return tuple(out.get(name) for name in LOSS_TERMS)
        loss_actor, loss_value, pred, target, l2 = self._direct_losses(d, tensordict)
        return loss_actor, loss_value, pred.detach().squeeze(-1), target.squeeze(-1), l2.detach()

    def update_losses(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss_actor, loss_value)``: the two terms an update steps on (``DDPGUpdater``),
        without the detached values :meth:`loss_terms` also returns."""
        d = self._direct()
        if d is None:
            return self.loss_terms(tensordict)[:2]
        return self._direct_losses(d, tensordict)[:2]

    def _direct_losses(self, d: _Direct, tensordict: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """Both losses, the critic's prediction ``(..., 1)``, the TD target ``(..., 1)`` and the
        action penalty (not detached), computed with the networks' own modules."""
        actor, critic, h = d.actor, d.critic, self.hidden_dtype
        obs, goal, action, next_obs, next_goal, reward, terminated = map(tensordict.get, d.keys)
        # actor and critic share the normaliser: each state is normalised once
        x, next_x = actor.input(obs, goal), actor.input(next_obs, next_goal)
        estimator = self._value_estimator
        with torch.no_grad():  # the clipped TD(0) target, in place on the target critic's output
            next_q = d.target_critic.from_input(next_x, d.target_actor.from_input(next_x, h), h)
            shape = next_q.shape  # (..., 1), as the batch's reward and terminated
            if reward.shape != shape:
                reward = reward.reshape(shape)
            if terminated.shape != shape:
                terminated = terminated.reshape(shape)
            target = (
                next_q.masked_fill_(terminated, 0.0)
                .mul_(estimator.gamma)
                .add_(reward)
                .clamp_(estimator.clip_min, estimator.clip_max)
            )
        pred = critic.from_input(x, action, h)
        loss_value = (pred - target).pow(2).mean()  # F.mse_loss: the same, slower
        pi = actor.from_input(x, h)
        # the critic is used, not trained, by the actor loss: see loss_actor
        with d.freeze_critic:
            q = critic.from_input(x, pi, h)
        # the critic's action scale is the loss's a_max; the unit box needs no divide
        loss_actor, l2 = self._actor_objective(
            q, pi, None if critic.unit_box else critic.action_scale
        )
        return loss_actor, loss_value, pred, target, l2

    def _actor_objective(self, q: torch.Tensor, action: torch.Tensor, a_max: torch.Tensor | None):
        """``−mean(Q) + action_l2 · mean((a / a_max)²)`` (``a_max=None``: actions already in
        [-1, 1]), and the penalty term."""
        l2 = (action if a_max is None else action / a_max).pow(2).mean()
        return torch.add(-q.mean(), l2, alpha=self.action_l2), l2

    def _target_nets(self) -> tuple[_ActorNet, _CriticNet]:
        """Copies of actor and critic whose tensors *are* DDPGLoss's target parameters.

        ``SoftUpdate`` and ``load_state_dict`` write those in place, so the copies are always
        current and no parameter swap is needed per update. They share the live normaliser, and
        are held in a tuple, not as submodules: the loss's state dict does not change.
        """
        nets = self.__dict__.get("_target_net_copies")
        if nets is None:
            normalizer = self.actor_network.module.normalizer
            nets = []
            for module, params in (
                (self.actor_network, self.target_actor_network_params),
                (self.value_network, self.target_value_network_params),
            ):
                twin = copy.deepcopy(module, memo={id(normalizer): normalizer})
                params.to_module(twin)
                nets.append(twin.module)
            nets = self.__dict__["_target_net_copies"] = tuple(nets)
        return nets

    def reference_forward(self, tensordict: TensorDictBase) -> TensorDict:
        """``DDPGLoss.forward``: TorchRL's route to the same losses (see :meth:`forward`)."""
        return super().forward(tensordict)

    def loss_actor(self, tensordict: TensorDictBase):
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
        loss, l2 = self._actor_objective(q, td.get(self._action_key), self._action_max)
        return loss, {"action_l2": l2.detach()}


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate`` (``θ′ ← θ′ + τ (θ − θ′)``) as one ``torch._foreach_lerp_`` over
    every target tensor: the same tensors, the same arithmetic, bit-identical targets.

    ``SoftUpdate.step`` lerps each network's parameter TensorDict through ``.data``, which builds
    new TensorDicts at each step; this makes one multi-tensor call instead
    (``benchmarks/throughput.py`` times both in whole update cycles). The tensor lists are taken once, at ``init_``,
    from the TensorDicts ``SoftUpdate`` itself keeps (whose tensors ``SoftUpdate`` and the loss's
    ``load_state_dict`` write in place).
    """

    def init_(self) -> None:
        super().init_()
        sources, targets = [], []
        for key, source in self._sources.items(True, True):
            key = (key,) if isinstance(key, str) else key
            sources.append(source)
            targets.append(self._targets.get(("target_" + key[0], *key[1:])))
        self._lists = (targets, sources)

    @torch.no_grad()
    def step(self) -> None:
        if not self.initialized:  # SoftUpdate's own error
            return super().step()
        for name in self._target_names:  # as SoftUpdate.step: the loss's properties run
            getattr(self.loss_module, name)
        targets, sources = self._lists
        if any(t.requires_grad for t in targets):
            raise RuntimeError("the target parameter is part of a graph.")
        torch._foreach_lerp_(targets, sources, 1 - self.eps)


class _no_grad_for:
    """Within the block, ``module``'s parameters that require grad do not (restored on exit).
    Reusable: the parameters are listed once, at construction."""

    def __init__(self, module: torch.nn.Module):
        self.params = [p for p in module.parameters() if p.requires_grad]

    def __enter__(self):
        for p in self.params:
            p.requires_grad_(False)

    def __exit__(self, *exc):
        for p in self.params:
            p.requires_grad_(True)
