"""The stage-2 agent: goal-conditioned actor + critic sharing one normaliser, and its checkpoint."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.errors import CheckpointError, ConfigError, first_line
from torchrl_goalmap.imports import resolve
from torchrl_goalmap.modules.actor import GoalConditionedActor, StochasticGoalActor
from torchrl_goalmap.modules.critic import GoalConditionedCritic
from torchrl_goalmap.modules.normalizer import GoalObsNormalizer
from torchrl_goalmap.objectives.off_policy import DETERMINISTIC, NetworkShape

NetFactory = Callable[[int, int, int], nn.Module]  # (obs_dim, goal_dim, action_dim) -> network
UNNAMED = "<no import path>"  # a factory object a policy file cannot name


@dataclass
class GoalAgent:
    actor: GoalConditionedActor | StochasticGoalActor
    critic: GoalConditionedCritic
    normalizer: GoalObsNormalizer
    # the import paths of the user's network factories ('' for the library's MLPs), recorded in
    # policy files so that whatever loads one rebuilds the same networks
    actor_factory: str = ""
    critic_factory: str = ""
    shape: NetworkShape = DETERMINISTIC

    def to(self, device) -> GoalAgent:
        """Actor, critic and normaliser on ``device`` (in place; returns the agent)."""
        self.actor.to(device)
        self.critic.to(device)
        self.normalizer.to(device)
        return self


def env_dims(env) -> tuple[int, int]:
    """(observation size, goal size) read off the env's specs."""
    spec = env.observation_spec
    return spec[keys.OBSERVATION].shape[-1], spec[keys.ACHIEVED_GOAL].shape[-1]


def user_net(
    factory: NetFactory,
    key: str,
    dims: tuple[int, int, int],
    in_dim: int,
    out_dim: int,
    why: str = "",
):
    """``factory(*dims)``, checked: an ``nn.Module`` mapping ``(n, in_dim)`` to ``(n, out_dim)``;
    anything else is one line naming ``key`` (and ``why`` the loss wants ``out_dim``)."""
    name = getattr(factory, "__qualname__", repr(factory))
    try:
        net = factory(*dims)
    except TypeError as err:
        raise ConfigError(
            f"recipe key {key!r}: {name} cannot be called as factory(obs_dim, goal_dim, "
            f"action_dim): {err}"
        ) from None
    if not isinstance(net, nn.Module):
        raise ConfigError(
            f"recipe key {key!r}: {name}{dims} returned a {type(net).__name__}; valid: an nn.Module"
        )
    try:
        with torch.no_grad():
            out = net(torch.zeros(2, in_dim))
    except Exception as err:  # noqa: BLE001 - a user's network: any failure is this one line
        raise ConfigError(
            f"recipe key {key!r}: {name}{dims} fails on inputs of shape (2, {in_dim}): "
            f"{type(err).__name__}: {first_line(err)}"
        ) from None
    if not isinstance(out, torch.Tensor) or tuple(out.shape) != (2, out_dim):
        shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        because = f" (this loss.kind asks for {why})" if why else ""
        raise ConfigError(
            f"recipe key {key!r}: {name}{dims} maps (2, {in_dim}) to {shape}; valid: "
            f"(2, {out_dim}){because}"
        )
    return net


def _networks(
    action_spec, obs_dim, cond_dim, num_cells, shape: NetworkShape, cond_key, actor_net, critic_fn
):
    """Actor and critic on (observation, ``cond_key``) sharing one normaliser; ``critic_fn()``
    builds the user's critic network after the actor (the networks' initialisations draw from
    torch's generator in this order)."""
    normalizer = GoalObsNormalizer(obs_dim, cond_dim)
    actor_cls = StochasticGoalActor if shape.stochastic else GoalConditionedActor
    pi = actor_cls(
        action_spec,
        obs_dim,
        cond_dim,
        normalizer,
        num_cells,
        in_keys=(keys.OBSERVATION, cond_key),
        net=actor_net,
    )
    q = GoalConditionedCritic(
        action_spec,
        obs_dim,
        cond_dim,
        normalizer,
        num_cells,
        in_keys=(keys.OBSERVATION, cond_key, keys.ACTION),
        net=critic_fn(),
        outputs=shape.critic_outputs,
        norm=shape.critic_norm,
    )
    return pi, q, normalizer


def make_agent(
    env,
    num_cells=(256, 256, 256),
    *,
    actor: NetFactory | str | None = None,
    critic: NetFactory | str | None = None,
    shape: NetworkShape = DETERMINISTIC,
) -> GoalAgent:
    """Stage 2's agent: actor π(observation, goal) and critic Q(observation, goal, action).

    ``actor``, ``critic``: factories (or their ``module:callable`` paths, ``policy.actor`` and
    ``policy.critic``) called as ``factory(obs_dim, goal_dim, action_dim)``, returning the
    network on the normalised, concatenated inputs: (observation, goal) → actions in [-1, 1]
    for the actor (a stochastic actor's: ``2 · action_dim`` outputs, location and scale), and
    (observation, goal, action) → Q (TQC's: its quantiles) for the critic. The agent keeps the
    normaliser, keys and action bounds around them. ``None``: MLPs of ``num_cells``.
    ``shape``: the networks the loss trains (``objectives.off_policy.network_shape``).
    """
    obs_dim, goal_dim = env_dims(env)
    action_dim = env.action_spec.shape[-1]
    dims = (obs_dim, goal_dim, action_dim)
    actor_fn, actor_path = resolve(actor, "policy.actor")
    critic_fn, critic_path = resolve(critic, "policy.critic")
    actor_out = 2 * action_dim if shape.stochastic else action_dim
    why = {
        "policy.actor": f"a stochastic actor: for each of {action_dim} actions a location "
        f"and a pre-softplus scale, no tanh; loss.kind ddpg or td3 takes a deterministic one"
        if shape.stochastic
        else f"a deterministic actor: {action_dim} actions in [-1, 1]; loss.kind sac, tqc, "
        f"crossq or redq takes a stochastic one of {2 * action_dim} outputs",
        "policy.critic": f"{shape.critic_outputs} return quantiles"
        if shape.critic_outputs > 1
        else "one Q value",
    }
    actor_net = actor_fn and user_net(
        actor_fn, "policy.actor", dims, obs_dim + goal_dim, actor_out, why["policy.actor"]
    )
    critic_in = obs_dim + goal_dim + action_dim
    pi, q, normalizer = _networks(
        env.action_spec,
        obs_dim,
        goal_dim,
        num_cells,
        shape,
        keys.GOAL,
        actor_net,
        lambda: (
            critic_fn
            and user_net(
                critic_fn,
                "policy.critic",
                dims,
                critic_in,
                shape.critic_outputs,
                why["policy.critic"],
            )
        ),
    )
    return GoalAgent(
        pi,
        q,
        normalizer,
        actor_factory=actor_path or (UNNAMED if actor_fn is not None else ""),
        critic_factory=critic_path or (UNNAMED if critic_fn is not None else ""),
        shape=shape,
    )


def make_instruction_agent(
    env, embedding_dim: int, num_cells=(256, 256, 256), shape: NetworkShape = DETERMINISTIC
) -> GoalAgent:
    """The end-to-end baselines' agent: the very networks of :func:`make_agent` (widths,
    normaliser, action bounds, the loss's ``shape``), reading the ``instruction_embedding``
    where stage 2 reads its ``goal``: actor π(observation, e(c)), critic Q(observation, e(c),
    action). No goal reaches them."""
    obs_dim, _ = env_dims(env)
    pi, q, normalizer = _networks(
        env.action_spec,
        obs_dim,
        embedding_dim,
        num_cells,
        shape,
        keys.INSTRUCTION_EMBEDDING,
        None,
        lambda: None,
    )
    return GoalAgent(pi, q, normalizer, shape=shape)


def save_policy(
    agent: GoalAgent, path: str | Path, *, task: str, num_cells, with_critic: bool = True, **info
) -> None:
    """Actor (and critic) with the normaliser statistics, all tensors; plain metadata in ``info``.

    ``with_critic=False`` writes only what acting needs (the zoo's files).
    """
    state = {
        "format": checkpoint.POLICY_FORMAT,
        "task": task,
        "num_cells": list(num_cells),
        "actor_factory": agent.actor_factory,
        "critic_factory": agent.critic_factory,
        "actor_kind": agent.shape.actor_kind,
        "critic_outputs": agent.shape.critic_outputs,
        "critic_norm": agent.shape.critic_norm,
        "actor": agent.actor.state_dict(),
        "normalizer": agent.normalizer.state_dict(),
        "info": info,
    }
    if with_critic:
        state["critic"] = agent.critic.state_dict()
    checkpoint.save(state, path)


def load_policy(
    path: str | Path,
    env,
    task: str,
    *,
    actor: NetFactory | str | None = None,
    critic: NetFactory | str | None = None,
    shape: NetworkShape | None = None,
) -> tuple[GoalAgent, dict]:
    """Rebuilds the agent for ``env`` from a policy checkpoint and checks the task and shapes.

    ``shape``: the networks the caller will train (``loss.kind``'s); a file of other networks
    (a deterministic actor where the loss trains a stochastic one) is one line. ``None``: the
    file's own, whatever it is (acting only).

    A policy trained with a user's network factory records its import path; the same factory
    must be named here (``actor``/``critic``, the recipe's ``policy.actor``/``policy.critic``)
    to load it. A checkpoint never imports code by itself: a recorded path nobody named is one
    line saying which key to set.
    """
    state = checkpoint.load(path, checkpoint.POLICY_FORMAT)
    if state["task"] != task:
        raise CheckpointError(
            f"policy {str(path)!r} was trained on {state['task']!r}, not {task!r}"
        )
    factories = {}
    for key, given in (("actor", actor), ("critic", critic)):
        recorded = state.get(f"{key}_factory", "") if key in state else ""
        given = given or None
        path_given = resolve(given, f"policy.{key}")[1] if given is not None else ""
        if recorded and recorded != UNNAMED and recorded != path_given:
            raise CheckpointError(
                f"policy {str(path)!r} was trained with policy.{key}={recorded!r}; set "
                f"policy.{key} to it to load this policy"
                + (f" (this recipe names {path_given!r})" if path_given else "")
            )
        if recorded == UNNAMED and given is None:
            raise CheckpointError(
                f"policy {str(path)!r} was trained with a {key} factory that has no import "
                f"path; pass {key}= to load_policy (Python) or train with policy.{key} set "
                f"to 'module:callable'"
            )
        if not recorded and given is not None and key in state:
            raise CheckpointError(
                f"policy {str(path)!r} was trained with the library's {key} MLP; this recipe "
                f"names policy.{key}={path_given or given!r} (unset it to load this policy)"
            )
        factories[key] = given if recorded else None
    saved = policy_shape(state)
    if shape is not None and (saved.actor_kind, saved.critic_outputs) != (
        shape.actor_kind,
        shape.critic_outputs,
    ):
        raise CheckpointError(
            f"policy {str(path)!r} has a {saved.actor_kind} actor and {saved.critic_outputs} "
            f"critic output(s); this recipe's loss.kind trains a {shape.actor_kind} actor and "
            f"{shape.critic_outputs}: train from scratch (policy.init_from='') or set the "
            f"loss.kind it was trained with"
        )
    agent = make_agent(env, state["num_cells"], shape=saved, **factories)
    load_agent_state(agent, state, path)
    return agent, state.get("info", {})


def policy_shape(state: dict) -> NetworkShape:
    """The networks a policy file holds (files written before other losses: DDPG's)."""
    return NetworkShape(
        stochastic=state.get("actor_kind", "deterministic") == "stochastic",
        critic_outputs=state.get("critic_outputs", 1),
        critic_norm=state.get("critic_norm", "none"),
    )


def load_agent_state(agent: GoalAgent, state: dict, path) -> None:
    """A policy file's actor, critic (where it has one) and normaliser into ``agent``; a file of
    other shapes is one line."""
    try:
        agent.actor.load_state_dict(state["actor"])
        if "critic" in state:
            agent.critic.load_state_dict(state["critic"])
        agent.normalizer.load_state_dict(state["normalizer"])
    except (RuntimeError, ValueError, KeyError) as err:
        # torch's message opens with a header line; the first mismatch says what differs
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        detail = next(
            (line for line in lines if "size mismatch" in line), lines[0] if lines else ""
        )
        raise CheckpointError(
            f"policy {str(path)!r} does not fit this env (is env.action_frame or "
            f"env.action_transform the one it was trained with?): {detail}"
        ) from None


def policy_info(path: str | Path) -> dict:
    """What a policy file records of its training (env steps, success, action frame …)."""
    return checkpoint.load(path, checkpoint.POLICY_FORMAT).get("info", {})


def policy_action_frame(path: str | Path) -> str:
    """The action frame (``env.action_frame``) a policy file was trained in."""
    return policy_info(path).get("action_frame", "identity")


def check_action_frame(path: str | Path, frame: str) -> None:
    """A policy acts only in the frame it was trained in: anything else is a clear error."""
    trained = policy_action_frame(path)
    if trained != frame:
        raise ConfigError(
            f"policy {str(path)!r} acts in action frame {trained!r}; this recipe asks for "
            f"env.action_frame={frame!r}: train one for it (policy.source=train) or use its run"
        )
