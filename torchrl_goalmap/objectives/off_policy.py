"""Stage 2's loss by ``loss.kind``: TorchRL's own off-policy losses on the goal-conditioned actor
and critic, each trained with HER by the same loop.

* ``ddpg`` — :class:`~torchrl_goalmap.objectives.ddpg.GoalDDPGLoss`, the paper's.
* ``td3`` — ``TD3Loss``: twin critics, smoothed target actions, the actor updated every other
  step (:data:`ACTOR_DELAY`); its TD target clipped to the returns the rewards allow, as DDPG's.
* ``sac`` — ``SACLoss`` (twin critics, a learned temperature).
* ``tqc`` — ``TQCLoss``: 2 critics of ``loss.quantiles`` return quantiles, the top 2 of each
  dropped from the pooled target (Kuznetsov et al.'s settings for the robotics tasks), its
  quantile Huber loss in one pass (:class:`GoalTQCLoss`).
* ``crossq`` — ``CrossQLoss``: no target networks; the critic sees current and next states in
  one batch, which a batch-normalised critic (``policy.critic_norm=batch``) is built for.
* ``redq`` — ``REDQLoss``: 10 critics, the target a minimum over 2 drawn at random
  (:class:`GoalREDQLoss`, which carries n-step transitions' ``steps_to_next_obs`` through it).

The last four act with a stochastic actor (:class:`~torchrl_goalmap.modules.actor.
StochasticGoalActor`). The entropy-regularised soft values can leave the range of the task's
returns, so their targets are left unclipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.objectives import CrossQLoss, REDQLoss, SACLoss, TD3Loss, TQCLoss
from torchrl.objectives.common import AUTO_LOSS_MASK_KEYS

from torchrl_goalmap import keys
from torchrl_goalmap.objectives.ddpg import (
    ClippedTD0Estimator,
    GoalDDPGLoss,
    set_value_estimator,
    target_clip,
)

STOCHASTIC_KINDS = ("sac", "tqc", "crossq", "redq")
LOSS_KINDS = ("ddpg", "td3", *STOCHASTIC_KINDS)
# TD3 steps its actor once per this many critic updates (Fujimoto et al.'s policy delay).
ACTOR_DELAY = {"td3": 2}


@dataclass(frozen=True)
class NetworkShape:
    """What a loss asks of the networks: a stochastic actor (``2 · action_dim`` outputs, a
    Gaussian's location and scale), the critic's outputs (1, or TQC's quantiles) and the
    normalisation of the library critic's hidden layers."""

    stochastic: bool = False
    critic_outputs: int = 1
    critic_norm: str = "none"

    @property
    def actor_kind(self) -> str:
        return "stochastic" if self.stochastic else "deterministic"


DETERMINISTIC = NetworkShape()  # DDPG's networks, and any policy file written before the others


def network_shape(kind: str, *, quantiles: int = 25, critic_norm: str = "none") -> NetworkShape:
    """The networks ``loss.kind=kind`` trains."""
    return NetworkShape(
        stochastic=kind in STOCHASTIC_KINDS,
        critic_outputs=quantiles if kind == "tqc" else 1,
        critic_norm=critic_norm,
    )


class GoalREDQLoss(REDQLoss):
    """TorchRL's ``REDQLoss`` on n-step transitions. Its ``forward`` keeps only ``"next"``, the
    observations and the action of a batch, so a root ``steps_to_next_obs`` (``loss.n_step``)
    would not reach the value estimator; it travels inside ``"next"`` instead, where the
    estimator is told to read it. On TD(0) batches, which carry no such key, it is REDQLoss."""

    STEPS = ("next", keys.STEPS_TO_NEXT_OBS)

    def make_value_estimator(self, *args, **kwargs):
        super().make_value_estimator(*args, **kwargs)
        self.value_estimator.set_keys(steps_to_next_obs=self.STEPS)

    def forward(self, tensordict):
        steps = tensordict.get(keys.STEPS_TO_NEXT_OBS, None)
        if steps is not None:
            tensordict = tensordict.copy()  # the caller's batch keeps its own layout
            tensordict.set(self.STEPS, steps)
        return super().forward(tensordict)


class QuantileHuber(torch.autograd.Function):
    """Per sample, the quantile Huber loss (κ = 1) of every predicted quantile against every
    target atom, averaged over both and summed over the critics, and its TD error (the mean
    absolute difference, the largest over the critics): TQC's critic loss as TorchRL's
    ``TQCLoss.qvalue_v2_loss`` computes it.

    That computation builds about a dozen tensors of critics × batch × quantiles × atoms in the
    forward and as many in autograd's backward, most of what a TQC update costs beyond SAC's on
    a CPU. The loss of a difference δ is w·c·(δ − c/2) with c = clip(δ, −1, 1) (Huber's ½δ²
    inside the unit, |δ| − ½ outside) and w = τ where δ ≥ 0, 1 − τ below, and its derivative in
    δ is w·c; so the forward keeps only that derivative's sum over the atoms, and the backward is
    one product. ``quantiles``: (critics, *batch, Q); ``target`` (no gradient): (*batch, atoms).
    """

    @staticmethod
    def forward(ctx, quantiles, target):
        delta = target.unsqueeze(0).unsqueeze(-2) - quantiles.unsqueeze(-1)
        n = quantiles.shape[-1]
        tau = ((torch.arange(n, device=delta.device, dtype=delta.dtype) + 0.5) / n).unsqueeze(-1)
        clipped = delta.clamp(-1.0, 1.0)
        slope = torch.where(delta < 0, 1.0 - tau, tau) * clipped  # the loss's derivative in δ
        loss = (slope * (delta - 0.5 * clipped)).mean(dim=(-1, -2)).sum(0)
        td_error = delta.abs().mean(dim=(-1, -2)).max(0).values
        ctx.save_for_backward(slope.sum(-1))
        ctx.pairs, ctx.dtype = delta.shape[-1] * delta.shape[-2], quantiles.dtype
        ctx.mark_non_differentiable(td_error)
        return loss, td_error

    @staticmethod
    def backward(ctx, grad_loss, _grad_td_error):
        (slope,) = ctx.saved_tensors
        grad = -slope * (grad_loss.unsqueeze(0).unsqueeze(-1) / ctx.pairs)
        return grad.to(ctx.dtype), None


class GoalTQCLoss(TQCLoss):
    """TorchRL's ``TQCLoss`` with its critic loss computed by :class:`QuantileHuber`: the same
    targets (``compute_target``) and critics, the same loss and gradients to rounding.

    The one-pass path covers the batches the library's replay buffer gives: no priority weights,
    no validity masks, the loss's ``reduction`` ``mean`` or ``sum``, vmapped critics. A batch or
    setting outside that (a user's prioritised buffer, ``deactivate_vmap``) takes TorchRL's own
    ``qvalue_v2_loss``, so no case changes its meaning."""

    def _one_pass_applies(self, tensordict) -> bool:
        if self.reduction not in ("mean", "sum") or self.deactivate_vmap:
            return False
        present = tensordict.keys(True)  # its `in` reads nested and one-element tuple keys alike
        if self.use_prioritized_weights in (True, "auto") and (
            self.tensor_keys.priority_weight in present
        ):
            return False
        if self.loss_mask_key == "auto":
            masks = AUTO_LOSS_MASK_KEYS
        else:
            masks = () if self.loss_mask_key is None else (self.loss_mask_key,)
        return not any(key in present for key in masks)

    def _critics(self, tensordict, params):
        def one(params):
            with params.to_module(self.qvalue_network, preserve_module_state=False):
                return self.qvalue_network(tensordict)

        return torch.vmap(one, randomness=self.vmap_randomness)(params)

    def qvalue_v2_loss(self, tensordict):
        if not self._one_pass_applies(tensordict):
            return super().qvalue_v2_loss(tensordict)
        target = self.compute_target(tensordict)
        critic_input = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        quantiles = self._critics(critic_input, self.qvalue_network_params).get(
            self.tensor_keys.state_action_value
        )
        if quantiles.ndim != tensordict.ndim + 2 or quantiles.shape[1:-1] != target.shape[:-1]:
            raise RuntimeError(
                f"TQC's critics gave quantiles of shape {tuple(quantiles.shape)} for targets of "
                f"shape {tuple(target.shape)}: expected (critics, *batch, quantiles)"
            )
        loss, td_error = QuantileHuber.apply(quantiles, target)
        loss = loss.mean() if self.reduction == "mean" else loss.sum()
        return loss, {"td_error": td_error}


def make_goal_loss(
    kind: str,
    actor,
    critic,
    *,
    gamma: float,
    action_l2: float = 1.0,
    reward_range: tuple[float, float] = (-1.0, 0.0),
    hidden_dtype: torch.dtype | None = None,
):
    """The ``kind`` loss on ``actor`` and ``critic``, with discount ``gamma``. ``action_l2`` and
    ``hidden_dtype`` are DDPG's own (other losses run wholly under the updater's autocast);
    ``reward_range`` bounds DDPG's and TD3's targets."""
    if kind == "ddpg":
        return GoalDDPGLoss(
            actor,
            critic,
            gamma=gamma,
            action_l2=action_l2,
            reward_range=reward_range,
            hidden_dtype=hidden_dtype,
        )
    if kind == "td3":
        loss = TD3Loss(actor, critic, action_spec=actor.action_spec, loss_function="l2")
        low, high = target_clip(gamma, reward_range)
        estimator = ClippedTD0Estimator(
            gamma=gamma, value_network=None, clip_min=low, clip_max=high
        )
        k = loss.tensor_keys
        estimator.set_keys(
            value=k.state_action_value, reward=k.reward, done=k.done, terminated=k.terminated
        )
        set_value_estimator(loss, estimator)
        return loss
    if kind == "sac":
        loss = SACLoss(actor, critic, loss_function="l2")
    elif kind == "tqc":
        loss = GoalTQCLoss(actor, critic, num_qvalue_nets=2, top_quantiles_to_drop_per_net=2)
    elif kind == "crossq":
        loss = CrossQLoss(actor, critic, loss_function="l2")
    elif kind == "redq":
        loss = GoalREDQLoss(actor, critic, loss_function="l2")
    else:
        raise ValueError(f"loss kind {kind!r}; valid: {', '.join(LOSS_KINDS)}")
    loss.make_value_estimator(gamma=gamma)
    return loss


def critic_loss_key(out) -> str:
    """The critic's loss entry of a loss's output (``loss_value`` for DDPG, ``loss_qvalue``
    for the others)."""
    return "loss_value" if "loss_value" in out.keys() else "loss_qvalue"
