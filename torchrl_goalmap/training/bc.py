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
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.objectives import BCLoss
from tqdm import tqdm

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.config import BaselineConfig
from torchrl_goalmap.data.expert import expert_pairs, make_pairs_buffer
from torchrl_goalmap.envs.snapshot import load_process_rng_state, process_rng_state
from torchrl_goalmap.errors import CheckpointError, TrainingStopped
from torchrl_goalmap.modules.agent import GoalAgent
from torchrl_goalmap.modules.pipeline import oracle_pipeline
from torchrl_goalmap.run_files import BC_STATE_FILE, CHECKPOINT_DIR
from torchrl_goalmap.training.optim import adam_implementation
from torchrl_goalmap.training.policy import StopRequests
from torchrl_goalmap.training.resume import check_same_seed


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

    With ``run_dir``, the training state goes to ``run_dir/checkpoint/bc_state.pt`` every
    ``cfg.bc_checkpoint_every`` steps and at a SIGTERM or SIGINT (then
    :class:`TrainingStopped`); ``resume=True`` goes on from it, to the bit: the same weights,
    normaliser, optimiser state, generators, and the pairs of the epoch still to draw.
    """
    start = time.perf_counter()
    with torch.no_grad():  # the encoders are fixed: embed the dataset once
        data = encoder(data.clone())
    agent.normalizer.update(data[keys.OBSERVATION], data[keys.INSTRUCTION_EMBEDDING])
    loss = BCLoss(agent.actor, loss_function="l2")
    params = list(loss.parameters())
    optim = torch.optim.Adam(params, lr=cfg.bc_lr, **adam_implementation(params))
    buffer = make_pairs_buffer(
        data.select(keys.OBSERVATION, keys.INSTRUCTION_EMBEDDING, keys.ACTION), cfg.bc_batch_size
    )
    path = Path(run_dir) / CHECKPOINT_DIR / BC_STATE_FILE if run_dir is not None else None
    step, value, before_s = 0, torch.zeros(()), 0.0
    if resume and path is not None and path.exists():
        step, value, before_s = _load_bc_state(path, agent, optim, buffer, seed)
        print(
            f"goalmap: resuming behaviour cloning from {str(path)!r} at step {step}, to the bit "
            "(as if never stopped)",
            file=sys.stderr,
        )

    def save() -> None:
        checkpoint.save(
            {
                "format": checkpoint.BC_STATE_FORMAT,
                "step": step,
                "seed": seed,
                "train_s": before_s + time.perf_counter() - start,  # across resumes
                "loss": value.detach(),
                "actor": agent.actor.state_dict(),
                "normalizer": agent.normalizer.state_dict(),
                "optim": optim.state_dict(),
                "sampler": dict(buffer.sampler.state_dict()),  # this epoch's pairs still to draw
                "process_rng": process_rng_state(),
            },
            path,
        )

    every = cfg.bc_checkpoint_every if path is not None else 0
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
        if path is not None:
            save()
        raise TrainingStopped(stop.signum, 0, path is not None, at=f"behaviour-cloning step {step}")
    policy = TensorDictSequential(encoder, agent.actor)
    return BCResult(agent, policy, before_s + time.perf_counter() - start, value.item())


def _load_bc_state(
    path: Path, agent: GoalAgent, optim, buffer, seed: int
) -> tuple[int, torch.Tensor, float]:
    state = checkpoint.load(path, checkpoint.BC_STATE_FORMAT)
    check_same_seed(state.get("seed"), seed, path)
    try:
        agent.actor.load_state_dict(state["actor"])
        agent.normalizer.load_state_dict(state["normalizer"])
        optim.load_state_dict(state["optim"])
        buffer.sampler.load_state_dict(state["sampler"])
        load_process_rng_state(state["process_rng"])
        return int(state["step"]), state["loss"], float(state["train_s"])
    except (KeyError, RuntimeError, ValueError) as err:
        raise CheckpointError(
            f"behaviour-cloning state {str(path)!r} does not fit this recipe's clone: "
            f"{str(err).splitlines()[0]}"
        ) from None
