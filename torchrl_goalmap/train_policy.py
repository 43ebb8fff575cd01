"""Stage 2: train the goal-conditioned policy with DDPG + HER.

collector (actor + exploration noise) → HER replay buffer → GoalDDPGLoss → Adam → SoftUpdate,
with deterministic evaluation on a separate env.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.objectives import SoftUpdate
from tqdm import tqdm

from torchrl_goalmap import keys
from torchrl_goalmap.agent import GoalAgent, make_agent, save_policy
from torchrl_goalmap.config import Recipe
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.errors import ConfigError
from torchrl_goalmap.evaluate import episode_metrics, goal_pairs, run_episodes, save_goal_pairs
from torchrl_goalmap.exploration import GaussianEpsilonNoise
from torchrl_goalmap.her import make_her_buffer
from torchrl_goalmap.losses import GoalDDPGLoss
from torchrl_goalmap.metrics import make_logger
from torchrl_goalmap.normalizer import NormalizerSnapshot

POLICY_FILE = "policy.pt"
GOAL_PAIRS_FILE = "goal_pairs.pt"
EPISODE_STEPS = 50  # every Fetch v4 task truncates at 50 steps


@dataclass
class PolicyResult:
    agent: GoalAgent
    env_steps: int
    wall_time_s: float
    evals: list[dict]


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)


def make_update(loss: GoalDDPGLoss, cfg) -> Callable[[TensorDict], TensorDict]:
    actor_params = list(loss.actor_network_params.values(True, True))
    critic_params = list(loss.value_network_params.values(True, True))
    optim_actor = torch.optim.Adam(actor_params, lr=cfg.lr_actor)
    optim_critic = torch.optim.Adam(critic_params, lr=cfg.lr_critic)

    def update(batch: TensorDict) -> TensorDict:
        out = loss(batch)
        # One backward over the sum is exact: each loss reaches only its own network's gradients
        # (the actor loss reads detached critic parameters, the critic loss a detached action).
        (out["loss_actor"] + out["loss_value"]).backward()
        optim_actor.step()
        optim_critic.step()
        optim_actor.zero_grad(set_to_none=True)
        optim_critic.zero_grad(set_to_none=True)
        return out.detach()

    return update


def make_collector(env, task: str, seed: int, policy, cfg):
    """One env in this process (``workers=1``), or one env in each of ``workers`` processes.

    Each worker steps its own env; a batch comes back stacked ``[workers, T]`` and is flattened
    worker by worker, so that every stored episode is contiguous, as HER requires (``T`` is a
    whole number of episodes: all Fetch v4 episodes last 50 steps and start aligned).
    """
    if cfg.workers == 1:
        return Collector(env, policy, frames_per_batch=cfg.frames_per_batch,
                         total_frames=cfg.total_frames)
    factories = [partial(make_env, task, seed=seed + 1 + i) for i in range(cfg.workers)]
    return MultiSyncCollector(factories, policy, frames_per_batch=cfg.frames_per_batch,
                              total_frames=cfg.total_frames, cat_results="stack")


def train_policy(
    recipe: Recipe,
    run_dir: str | Path | None = None,
    *,
    on_eval: Callable[[dict], None] | None = None,
    progress: bool = True,
) -> PolicyResult:
    """Trains the policy of ``recipe``; writes ``policy.pt`` and ``goal_pairs.pt`` to ``run_dir``."""
    cfg = recipe.policy
    if cfg.workers < 1 or cfg.frames_per_batch % (EPISODE_STEPS * cfg.workers):
        raise ConfigError(
            f"policy.frames_per_batch={cfg.frames_per_batch} must be a multiple of "
            f"{EPISODE_STEPS} x policy.workers={cfg.workers}, so that every stored episode "
            f"stays whole for HER"
        )
    seed_everything(recipe.seed)
    task = recipe.env.task

    # --- environments: one for training, one for deterministic evaluation
    env = make_env(task, seed=recipe.seed)
    eval_env = make_env(task, seed=recipe.seed + 10_000)

    # --- agent; the collection policy normalises with a snapshot it can ship to workers
    agent = make_agent(env, cfg.num_cells)
    snapshot = NormalizerSnapshot(agent.normalizer)
    exploration = TensorDictSequential(
        agent.actor.collection_copy(snapshot),
        GaussianEpsilonNoise(env.action_spec, cfg.noise_std, cfg.random_eps),
    )

    # --- loss, target updates, optimisers
    loss = GoalDDPGLoss(agent.actor, agent.critic, gamma=cfg.gamma, action_l2=cfg.action_l2)
    target_update = SoftUpdate(loss, tau=cfg.tau)
    update = make_update(loss, cfg)

    # --- replay buffer with hindsight relabelling
    capacity = max(EPISODE_STEPS, cfg.buffer_size // EPISODE_STEPS * EPISODE_STEPS)
    buffer = make_her_buffer(capacity, cfg.batch_size, her_ratio=cfg.her_ratio,
                             strategy=cfg.her_strategy,
                             reward_threshold=cfg.reward_threshold)

    # --- collector
    collector = make_collector(env, task, recipe.seed, exploration, cfg)

    logger = make_logger(recipe.logger.backend, run_dir, "policy", recipe.logger.project) \
        if run_dir is not None else None
    evals: list[dict] = []
    env_steps, next_eval, start = 0, cfg.eval_every_frames, time.perf_counter()
    bar = tqdm(total=cfg.total_frames, desc=f"policy {task}", unit="step", disable=not progress)

    eval_time = 0.0

    def evaluate() -> dict:
        nonlocal eval_time
        t0 = time.perf_counter()
        # wall_s counts training (collection + updates), not the evaluations themselves
        train_s = t0 - start - eval_time
        metrics = episode_metrics(run_episodes(eval_env, agent.actor, cfg.eval_episodes))
        eval_time += time.perf_counter() - t0
        record = {"env_steps": env_steps, "wall_s": train_s, **metrics}
        evals.append(record)
        if logger is not None:
            logger.log_scalar("eval/success_rate", metrics["success_rate"], step=env_steps)
        if on_eval is not None:
            on_eval(record)
        bar.set_postfix(success=f"{metrics['success_rate']:.2f}")
        return record

    for batch in collector:
        batch = batch.reshape(-1)
        agent.normalizer.update(batch[keys.OBSERVATION], batch[keys.GOAL],
                                batch[keys.NEXT_ACHIEVED_GOAL])
        buffer.extend(batch)
        for _ in range(cfg.updates_per_batch):
            out = update(buffer.sample())
        target_update.step()
        snapshot.sync_from(agent.normalizer)
        if cfg.workers > 1:
            collector.update_policy_weights_(exploration)
        env_steps += batch.numel()
        bar.update(batch.numel())
        if logger is not None and cfg.updates_per_batch:
            logger.log_scalar("loss/actor", out["loss_actor"].item(), step=env_steps)
            logger.log_scalar("loss/critic", out["loss_value"].item(), step=env_steps)
            logger.log_scalar("train/episode_success", batch["next", keys.SUCCESS][
                batch["next", keys.DONE].squeeze(-1)].float().mean().item(), step=env_steps)
        if cfg.eval_every_frames and env_steps >= next_eval:
            evaluate()
            next_eval += cfg.eval_every_frames
    collector.shutdown()
    if not evals or evals[-1]["env_steps"] != env_steps:
        evaluate()
    bar.close()
    wall = time.perf_counter() - start

    if run_dir is not None:
        run_dir = Path(run_dir)
        save_policy(agent, run_dir / POLICY_FILE, task=task, num_cells=cfg.num_cells,
                    env_steps=env_steps, success_rate=evals[-1]["success_rate"])
        # The distance head learns from where the policy really gets: (asked g, reached g′).
        if cfg.goal_pairs_episodes:
            pairs = goal_pairs(run_episodes(eval_env, agent.actor, cfg.goal_pairs_episodes))
            save_goal_pairs(pairs, run_dir / GOAL_PAIRS_FILE)
    env.close()
    eval_env.close()
    return PolicyResult(agent, env_steps, wall, evals)
