"""The behaviour-cloning baseline: a deterministic tanh MLP actor π(observation, e(c)) trained
with TorchRL's ``BCLoss`` (L2: the expert is deterministic) on an expert's (instruction,
observation, action) pairs.

The expert is a stage 2 policy handed the demonstrated goal g* of each instruction (the oracle
pipeline, deterministic): the clone's ceiling, recorded beside it. The clone's network is
stage 2's actor with the instruction embedding where the goal was (the very widths, normaliser
and action bounds), its normaliser fitted once on the dataset.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.objectives import BCLoss
from tqdm import tqdm

from torchrl_goalmap import keys
from torchrl_goalmap.assets import zoo_path
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.config import Recipe
from torchrl_goalmap.data.expert import expert_pairs, make_pairs_buffer
from torchrl_goalmap.data.instructions import InstructionSet
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.modules.agent import GoalAgent, load_policy, make_instruction_agent
from torchrl_goalmap.modules.pipeline import oracle_pipeline
from torchrl_goalmap.seeding import Seeds
from torchrl_goalmap.tasks import EPISODE_STEPS
from torchrl_goalmap.training.optim import adam_implementation


@dataclass
class ExpertData:
    pairs: TensorDict  # [N]: instruction, observation, action
    expert_success_rate: float
    episodes: int


@dataclass
class BCResult:
    agent: GoalAgent
    policy: TensorDictSequential  # encoder → actor
    wall_time_s: float
    final_loss: float


def expert_file(recipe: Recipe):
    source = recipe.baseline.bc_expert
    return zoo_path(recipe.env.task) if source == "zoo" else source


def record_expert(
    recipe: Recipe, instructions: InstructionSet, pairs: int, seed: int | None = None
) -> ExpertData:
    """Exactly ``pairs`` state-action pairs of the expert following ``instructions`` (drawn at
    random per episode, seeded), and the expert's success over the episodes it took."""
    task = recipe.env.task
    env = make_env(
        recipe.env,
        seed=Seeds(recipe.seed).expert if seed is None else seed,
        instructions=instructions,
        action_frame=recipe.env.action_frame,
    )
    agent, _ = load_policy(
        expert_file(recipe), env, task, actor=recipe.policy.actor, critic=recipe.policy.critic
    )
    episodes = math.ceil(pairs / EPISODE_STEPS)
    rollouts = run_episodes(env, oracle_pipeline(agent.actor), episodes)
    env.close()
    return ExpertData(
        expert_pairs(rollouts, pairs), episode_metrics(rollouts)["success_rate"], episodes
    )


def train_bc(
    recipe: Recipe, instructions: InstructionSet, data: TensorDict, *, progress: bool = False
) -> BCResult:
    """Clones ``data`` (:func:`record_expert`) for ``baseline.bc_steps`` steps."""
    cfg = recipe.baseline
    start = time.perf_counter()
    env = make_env(recipe.env, instructions=instructions, action_frame=recipe.env.action_frame)
    agent = make_instruction_agent(env, instructions.embedding_dim, recipe.policy.num_cells)
    env.close()
    encoder = instructions.make_encoder()
    with torch.no_grad():  # the encoders are fixed: embed the dataset once
        data = encoder(data.clone())
    agent.normalizer.update(data[keys.OBSERVATION], data[keys.INSTRUCTION_EMBEDDING])
    loss = BCLoss(agent.actor, loss_function="l2")
    params = list(loss.parameters())
    optim = torch.optim.Adam(params, lr=cfg.bc_lr, **adam_implementation(params))
    buffer = make_pairs_buffer(
        data.select(keys.OBSERVATION, keys.INSTRUCTION_EMBEDDING, keys.ACTION), cfg.bc_batch_size
    )
    value = torch.zeros(())
    for _ in tqdm(range(cfg.bc_steps), desc="behaviour cloning", disable=not progress):
        value = loss(buffer.sample())["loss_bc"]
        optim.zero_grad(set_to_none=True)
        value.backward()
        optim.step()
    policy = TensorDictSequential(encoder, agent.actor)
    return BCResult(agent, policy, time.perf_counter() - start, value.item())


def evaluate_instruction_policy(
    recipe: Recipe, instructions: InstructionSet, policy, episodes: int
) -> dict:
    """Success of an end-to-end policy (encoder → actor) on ``instructions``, in turn, against
    each one's g*: the env's own success."""
    env = make_env(
        recipe.env,
        seed=Seeds(recipe.seed).instruction_eval,
        instructions=instructions,
        instruction_order="cycle",
        action_frame=recipe.env.action_frame,
    )
    metrics = episode_metrics(run_episodes(env, policy, episodes))
    env.close()
    return metrics
