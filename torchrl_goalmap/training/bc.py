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
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.objectives import BCLoss
from tqdm import tqdm

from torchrl_goalmap import keys
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.config import BaselineConfig
from torchrl_goalmap.data.expert import expert_pairs, make_pairs_buffer
from torchrl_goalmap.errors import TrainingStopped
from torchrl_goalmap.modules.agent import GoalAgent
from torchrl_goalmap.modules.pipeline import oracle_pipeline
from torchrl_goalmap.training.checkpointer import RNG, RunCheckpoint, check_same_seed, rng_part
from torchrl_goalmap.training.optim import adam_implementation
from torchrl_goalmap.training.policy import StopRequests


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


def record_expert(env, expert, pairs: int, episode_steps: int) -> ExpertData:
    """Exactly ``pairs`` state-action pairs of ``expert`` (an actor on (observation, goal))
    handed each episode's g* in ``env`` (an instructed env: its instructions drawn at random
    per episode, seeded), and the expert's success over the episodes it took."""
    episodes = math.ceil(pairs / episode_steps)
    rollouts = run_episodes(env, oracle_pipeline(expert), episodes)
    return ExpertData(
        expert_pairs(rollouts, pairs), episode_metrics(rollouts)["success_rate"], episodes
    )


def train_bc(
    cfg: BaselineConfig,
    agent: GoalAgent,
    encoder,
    data: TensorDict,
    *,
    seed: int,
    progress: bool = False,
    run_dir: str | Path | None = None,
    resume: bool = False,
) -> BCResult:
    """Clones ``data`` (:func:`record_expert`) into ``agent`` (an instruction agent:
    :func:`~torchrl_goalmap.modules.agent.make_instruction_agent`) for ``cfg.bc_steps`` steps;
    ``encoder``: the instruction encoder, fixed, ahead of its actor.

    With ``run_dir``, the training state goes to ``run_dir/checkpoint/`` every
    ``cfg.bc_checkpoint_every`` steps and at a SIGTERM or SIGINT (then
    :class:`TrainingStopped`); ``resume=True`` goes on from it, to the bit: the same weights,
    normaliser, optimiser state, generators, and the pairs of the epoch still to draw.
    """
    start = time.perf_counter()
    with torch.no_grad():  # the encoders are fixed: embed the dataset once
        data = encoder(data.clone())
    agent.normalizer.update(data[keys.OBSERVATION], data[keys.INSTRUCTION_EMBEDDING])
    with warnings.catch_warnings():
        # BCLoss keeps no target network, yet its base class asks every loss to annotate one
        # ("target_actor_network_params wasn't part of the annotations"): noise, not a fault
        warnings.filterwarnings("ignore", message="The name target_", category=UserWarning)
        loss = BCLoss(agent.actor, loss_function="l2")
    params = list(loss.parameters())
    optim = torch.optim.Adam(params, lr=cfg.bc_lr, **adam_implementation(params))
    buffer = make_pairs_buffer(
        data.select(keys.OBSERVATION, keys.INSTRUCTION_EMBEDDING, keys.ACTION), cfg.bc_batch_size
    )
    checkpoints = RunCheckpoint(run_dir, "bc") if run_dir is not None else None
    # what the next step depends on: weights, normaliser, optimiser, the pairs of the epoch
    # still to draw, and the generators
    parts = {
        "actor": agent.actor,
        "normalizer": agent.normalizer,
        "optim": optim,
        "sampler": buffer.sampler,
        RNG: rng_part(),
    }
    step, value, before_s = 0, torch.zeros(()), 0.0
    progress = checkpoints.progress() if resume and checkpoints is not None else None
    if progress is not None:
        check_same_seed(progress.get("seed"), seed, checkpoints.latest())
        found = checkpoints.restore(parts)
        step, before_s = int(progress["step"]), float(progress["train_s"])
        value = torch.tensor(progress["loss"])
        print(
            f"goalmap: resuming behaviour cloning from {str(found)!r} at step {step}, to the bit "
            "(every part of its state as saved)",
            file=sys.stderr,
        )

    def save() -> None:
        progress = {
            "step": step,
            "seed": seed,
            "train_s": before_s + time.perf_counter() - start,  # across resumes
            "loss": value.item(),
        }
        checkpoints.save(step, parts, progress)

    every = cfg.bc_checkpoint_every if checkpoints is not None else 0
    bar = tqdm(
        total=cfg.bc_steps,
        initial=step,
        desc="behaviour cloning",
        disable=None if progress else True,
    )
    with StopRequests() as stop:
        while step < cfg.bc_steps and stop.signum is None:
            value = loss(buffer.sample())["loss_bc"]
            optim.zero_grad(set_to_none=True)
            value.backward()
            optim.step()
            step += 1
            bar.update(1)
            if every and step % every == 0:
                save()
    bar.close()
    if stop.signum is not None:
        if checkpoints is not None:
            save()
        raise TrainingStopped(
            stop.signum, 0, checkpoints is not None, at=f"behaviour-cloning step {step}"
        )
    policy = TensorDictSequential(encoder, agent.actor)
    return BCResult(agent, policy, before_s + time.perf_counter() - start, value.item())
