"""The stage-2 agent: goal-conditioned actor + critic sharing one normaliser, and its checkpoint."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.errors import CheckpointError, ConfigError
from torchrl_goalmap.modules.actor import GoalConditionedActor
from torchrl_goalmap.modules.critic import GoalConditionedCritic
from torchrl_goalmap.modules.normalizer import GoalObsNormalizer


@dataclass
class GoalAgent:
    actor: GoalConditionedActor
    critic: GoalConditionedCritic
    normalizer: GoalObsNormalizer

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


def make_agent(env, num_cells=(256, 256, 256)) -> GoalAgent:
    """Stage 2's agent: actor π(observation, goal) and critic Q(observation, goal, action)."""
    obs_dim, goal_dim = env_dims(env)
    normalizer = GoalObsNormalizer(obs_dim, goal_dim)
    actor = GoalConditionedActor(env.action_spec, obs_dim, goal_dim, normalizer, num_cells)
    critic = GoalConditionedCritic(env.action_spec, obs_dim, goal_dim, normalizer, num_cells)
    return GoalAgent(actor, critic, normalizer)


def make_instruction_agent(env, embedding_dim: int, num_cells=(256, 256, 256)) -> GoalAgent:
    """The end-to-end baselines' agent: the very networks of :func:`make_agent` (widths,
    normaliser, action bounds), reading the ``instruction_embedding`` where stage 2 reads its
    ``goal``: actor π(observation, e(c)), critic Q(observation, e(c), action). No goal reaches
    them."""
    obs_dim, _ = env_dims(env)
    normalizer = GoalObsNormalizer(obs_dim, embedding_dim)
    emb = keys.INSTRUCTION_EMBEDDING
    actor = GoalConditionedActor(
        env.action_spec,
        obs_dim,
        embedding_dim,
        normalizer,
        num_cells,
        in_keys=(keys.OBSERVATION, emb),
    )
    critic = GoalConditionedCritic(
        env.action_spec,
        obs_dim,
        embedding_dim,
        normalizer,
        num_cells,
        in_keys=(keys.OBSERVATION, emb, keys.ACTION),
    )
    return GoalAgent(actor, critic, normalizer)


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
        "actor": agent.actor.state_dict(),
        "normalizer": agent.normalizer.state_dict(),
        "info": info,
    }
    if with_critic:
        state["critic"] = agent.critic.state_dict()
    checkpoint.save(state, path)


def load_policy(path: str | Path, env, task: str) -> tuple[GoalAgent, dict]:
    """Rebuilds the agent for ``env`` from a policy checkpoint; checks the task and shapes."""
    state = checkpoint.load(path, checkpoint.POLICY_FORMAT)
    if state["task"] != task:
        raise CheckpointError(
            f"policy {str(path)!r} was trained on {state['task']!r}, not {task!r}"
        )
    agent = make_agent(env, state["num_cells"])
    try:
        agent.actor.load_state_dict(state["actor"])
        if "critic" in state:
            agent.critic.load_state_dict(state["critic"])
        agent.normalizer.load_state_dict(state["normalizer"])
    except (RuntimeError, ValueError, KeyError) as err:
        raise CheckpointError(
            f"policy {str(path)!r} does not fit this env: {str(err).splitlines()[0]}"
        ) from None
    return agent, state.get("info", {})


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
