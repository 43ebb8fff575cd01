"""Stage 2: train the goal-conditioned policy with DDPG + HER.

collector (actor + exploration noise) → HER replay buffer → GoalDDPGLoss → Adam →
ForeachSoftUpdate (TorchRL's SoftUpdate), with deterministic evaluation on a separate env.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from tqdm import tqdm

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.assets import zoo_path
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.collectors.local import make_collector, shutdown_collector
from torchrl_goalmap.config import Recipe
from torchrl_goalmap.data.goal_pairs import goal_pairs, save_goal_pairs
from torchrl_goalmap.data.her import make_her_buffer, stored_keys
from torchrl_goalmap.envs import GRASPABLE_TASKS, make_env
from torchrl_goalmap.errors import CheckpointError, ConfigError
from torchrl_goalmap.modules.agent import GoalAgent, load_policy, make_agent, save_policy
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.modules.normalizer import NormalizerSnapshot
from torchrl_goalmap.modules.precision import hidden_dtype
from torchrl_goalmap.objectives.ddpg import ForeachSoftUpdate, GoalDDPGLoss
from torchrl_goalmap.record import cpu_model, make_logger
from torchrl_goalmap.run_files import BUFFER_DIR, GOAL_PAIRS_FILE, POLICY_FILE, TRAIN_STATE_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.tasks import EPISODE_STEPS


@dataclass
class PolicyResult:
    agent: GoalAgent
    env_steps: int
    wall_time_s: float
    evals: list[dict]


def adam_implementation(params: list[torch.Tensor]) -> dict:
    """Adam's keyword for its fastest implementation on these parameters' device: ``fused`` (one
    kernel per step for all tensors: CPU and CUDA) or ``foreach`` (one multi-tensor launch per
    operation). Both compute the same update as the default per-tensor loop, which CPU Adam
    otherwise uses. On two CPU cores, batch 1024, a whole plain-PyTorch DDPG update took 15.6 ms
    with fused, 16.2 ms with foreach and 16.5 ms with the default (benchmarks/throughput.py,
    ``update_ms``)."""
    if all(p.device.type in ("cpu", "cuda") and p.dtype in (torch.float32, torch.float64)
           for p in params):
        return {"fused": True, "foreach": False}
    return {"fused": False, "foreach": True}


class DDPGUpdater:
    """One DDPG update step and the soft target update, with a state dict.

    One Adam steps both networks: a single parameter group when the two learning rates agree
    (one fused kernel per step), else one group per network. The arithmetic is that of an Adam
    per network; one optimiser saves its per-step overhead (~20-45 us of an update at batch 1024
    on two cores, ~70 us on one thread: runs/ probes, 2026-12-15).
    """

    def __init__(self, loss: GoalDDPGLoss, cfg):
        self.loss = loss
        # The networks' parameter TensorDicts also hold the action-box buffers: Adam would skip
        # them at every step, and that skipping cost ~16-20 us per fused step (one thread).
        actor, critic = ([t for t in ts if t.requires_grad] for ts in self._network_tensors())
        self._adam_impl = adam_implementation(actor + critic)
        groups = ([{"params": actor + critic, "lr": cfg.lr_actor}] if cfg.lr_actor == cfg.lr_critic
                  else [{"params": actor, "lr": cfg.lr_actor}, {"params": critic, "lr": cfg.lr_critic}])
        self.optim = torch.optim.Adam(groups, **self._adam_impl)
        self.target_update = ForeachSoftUpdate(loss, tau=cfg.tau)

    def update(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        """One update on ``batch``; its ``loss_actor`` and ``loss_value``, detached."""
        loss_actor, loss_value = self.loss.update_losses(batch)
        # One backward over the sum is exact: each loss reaches only its own network's gradients
        # (the actor loss reads detached critic parameters, the critic loss a detached action).
        (loss_actor + loss_value).backward()
        self.optim.step()
        self.optim.zero_grad(set_to_none=True)
        return {"loss_actor": loss_actor.detach(), "loss_value": loss_value.detach()}

    def update_targets(self) -> None:
        self.target_update.step()

    def _network_tensors(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Every tensor of the actor's and the critic's parameter TensorDicts (action-box
        buffers included), in the order the optimisers up to 9b2497c listed them."""
        return (list(self.loss.actor_network_params.values(True, True)),
                list(self.loss.value_network_params.values(True, True)))

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Loads a state of this updater, or of an older one (an Adam per network, foreach or
        fused; an Adam listing the action-box buffers): the loss and each parameter's Adam
        moments; the learning rates and the Adam implementation stay this updater's."""
        saved = [state["optim"]] if "optim" in state else [state["optim_actor"], state["optim_critic"]]
        moments = [sd["state"].get(i) for sd in saved for g in sd["param_groups"] for i in g["params"]]
        current = self.optim.state_dict()
        n = sum(len(g["params"]) for g in current["param_groups"])
        # states saved before the buffers left the optimiser list them too, with no moments
        tensors = [t for ts in self._network_tensors() for t in ts]
        if len(moments) == len(tensors) != n and all(
                m is None for m, t in zip(moments, tensors, strict=True) if not t.requires_grad):
            moments = [m for m, t in zip(moments, tensors, strict=True) if t.requires_grad]
        if len(moments) != n:
            raise CheckpointError(f"the saved optimiser state holds {len(moments)} parameters; "
                                  f"this actor and critic have {n}")
        self.loss.load_state_dict(state["loss"])
        current["state"] = {i: m for i, m in enumerate(moments) if m is not None}
        self.optim.load_state_dict(current)


class _TrainClock:
    """Training wall time, excluding evaluations and checkpointing, carried across resumes."""

    def __init__(self, already_s: float = 0.0):
        self._start = time.perf_counter() - already_s
        self._paused_s = 0.0

    def train_s(self) -> float:
        return time.perf_counter() - self._start - self._paused_s

    @contextmanager
    def paused(self):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._paused_s += time.perf_counter() - t0


def save_train_state(path: Path, agent: GoalAgent, updater: DDPGUpdater, buffer, **progress):
    buffer.dumps(path.parent / BUFFER_DIR)
    checkpoint.save({"format": checkpoint.TRAIN_STATE_FORMAT, "updater": updater.state_dict(),
                     "normalizer": agent.normalizer.state_dict(), "torch_rng": torch.get_rng_state(),
                     **progress}, path)


def load_train_state(path: Path, agent: GoalAgent, updater: DDPGUpdater, buffer) -> dict:
    state = checkpoint.load(path, checkpoint.TRAIN_STATE_FORMAT)
    updater.load_state_dict(state["updater"])
    agent.normalizer.load_state_dict(state["normalizer"])
    buffer.loads(path.parent / BUFFER_DIR)
    torch.set_rng_state(state["torch_rng"])
    return {k: state[k] for k in ("env_steps", "train_s", "next_eval", "evals")}


def load_initial_policy(init_from: str, env, task: str) -> GoalAgent:
    """``"zoo"``: the zoo's policy for ``task``; otherwise a path to a ``policy.pt``."""
    if init_from == "zoo":
        init_from = zoo_path(task)
    agent, _ = load_policy(init_from, env, task)
    return agent


def train_policy(
    recipe: Recipe,
    run_dir: str | Path | None = None,
    *,
    on_eval: Callable[[dict], None] | None = None,
    progress: bool = True,
    resume: bool = False,
) -> PolicyResult:
    """Trains the policy of ``recipe``; writes ``policy.pt`` and ``goal_pairs.pt`` to ``run_dir``.

    Every ``policy.checkpoint_every_frames`` env steps the whole training state (networks,
    targets, optimisers, normaliser, replay buffer, evaluations) goes to ``run_dir``;
    ``resume=True`` continues from it.
    """
    cfg = recipe.policy
    if cfg.collector not in ("sync", "async"):
        raise ConfigError(f"policy.collector={cfg.collector!r}; valid: 'sync', 'async'")
    per_batch_workers = cfg.workers if cfg.collector == "sync" else 1
    if cfg.workers < 1 or cfg.envs_per_worker < 1:
        raise ConfigError(f"policy.workers={cfg.workers}, policy.envs_per_worker="
                          f"{cfg.envs_per_worker}; both must be at least 1")
    per_batch_envs = per_batch_workers * cfg.envs_per_worker
    update_dtype = hidden_dtype(cfg.update_precision)  # validates the key before any work
    if cfg.grasped_start and (recipe.env.task not in GRASPABLE_TASKS
                              or not 0.0 < cfg.grasped_start <= 1.0):
        raise ConfigError(
            f"policy.grasped_start={cfg.grasped_start} with env.task={recipe.env.task!r}: a "
            f"probability in (0, 1] for {', '.join(GRASPABLE_TASKS)} only (the other tasks block "
            f"the gripper); 0 turns it off")
    if cfg.frames_per_batch % (EPISODE_STEPS * per_batch_envs):
        raise ConfigError(
            f"policy.frames_per_batch={cfg.frames_per_batch} must be a multiple of "
            f"{EPISODE_STEPS} x {per_batch_envs} (policy.workers={cfg.workers}, "
            f"policy.envs_per_worker={cfg.envs_per_worker}, collector {cfg.collector}), so that "
            f"every stored episode stays whole for HER"
        )
    seed_everything(recipe.seed)
    task = recipe.env.task

    # --- environments: one for training, one for deterministic evaluation
    env = make_env(task, seed=recipe.seed, action_frame=recipe.env.action_frame,
                   grasped_start=cfg.grasped_start)
    eval_env = make_env(task, seed=recipe.seed + 10_000, action_frame=recipe.env.action_frame)

    # --- agent; the collection policy normalises with a snapshot it can ship to workers
    agent = make_agent(env, cfg.num_cells)
    if cfg.init_from:
        agent = load_initial_policy(cfg.init_from, env, task)
    snapshot = NormalizerSnapshot(agent.normalizer)
    exploration = TensorDictSequential(
        agent.actor.collection_copy(snapshot),
        GaussianEpsilonNoise(env.action_spec, cfg.noise_std, cfg.random_eps),
    )

    # --- loss, optimisers, target updates
    loss = GoalDDPGLoss(agent.actor, agent.critic, gamma=cfg.gamma, action_l2=cfg.action_l2,
                        hidden_dtype=update_dtype)
    updater = DDPGUpdater(loss, cfg)

    # --- replay buffer with hindsight relabelling
    capacity = max(EPISODE_STEPS, cfg.buffer_size // EPISODE_STEPS * EPISODE_STEPS)
    buffer = make_her_buffer(capacity, cfg.batch_size, her_ratio=cfg.her_ratio,
                             strategy=cfg.her_strategy,
                             reward_threshold=cfg.reward_threshold)

    # --- resume: everything a stopped run needs to go on where its last checkpoint left it
    progress_state = {"env_steps": 0, "train_s": 0.0, "next_eval": cfg.eval_every_frames,
                      "evals": []}
    state_path = Path(run_dir) / TRAIN_STATE_FILE if run_dir is not None else None
    if resume and state_path is not None and state_path.exists():
        progress_state = load_train_state(state_path, agent, updater, buffer)
    evals: list[dict] = progress_state["evals"]
    env_steps, next_eval = progress_state["env_steps"], progress_state["next_eval"]
    remaining = cfg.total_frames - env_steps

    # --- collector
    collector = make_collector(env, task, recipe.seed + env_steps, exploration, cfg, remaining,
                               action_frame=recipe.env.action_frame) \
        if remaining > 0 else None

    logger = make_logger(recipe.logger.backend, run_dir, "policy", recipe.logger.project) \
        if run_dir is not None else None
    bar = tqdm(total=cfg.total_frames, initial=env_steps, desc=f"policy {task}", unit="step",
               disable=not progress)
    clock = _TrainClock(progress_state["train_s"])

    def evaluate() -> dict:
        with clock.paused():
            metrics = episode_metrics(run_episodes(eval_env, agent.actor, cfg.eval_episodes))
        # wall_s counts training (collection + updates), not the evaluations themselves; cpu
        # names the machine that ran it (a resumed run may span machines)
        record = {"env_steps": env_steps, "wall_s": clock.train_s(), "cpu": cpu_model(), **metrics}
        evals.append(record)
        if logger is not None:
            logger.log_scalar("eval/success_rate", metrics["success_rate"], step=env_steps)
        if on_eval is not None:
            on_eval(record)
        bar.set_postfix(success=f"{metrics['success_rate']:.2f}")
        return record

    next_checkpoint = env_steps + cfg.checkpoint_every_frames
    keep = None
    for batch in collector or ():
        batch = batch.reshape(-1)  # worker by worker: episodes stay contiguous
        agent.normalizer.update(batch[keys.OBSERVATION], batch[keys.GOAL],
                                batch[keys.NEXT_ACHIEVED_GOAL])
        keep = keep or stored_keys(batch, loss.in_keys, buffer)
        buffer.extend(batch.select(*keep))
        for _ in range(cfg.updates_per_batch):
            out = updater.update(buffer.sample())
        updater.update_targets()
        snapshot.sync_from(agent.normalizer)
        if cfg.workers > 1:
            collector.update_policy_weights_(exploration)
        env_steps += batch.numel()
        bar.update(batch.numel())
        if logger is not None and cfg.updates_per_batch:
            logger.log_scalar("loss/actor", out["loss_actor"].item(), step=env_steps)
            logger.log_scalar("loss/critic", out["loss_value"].item(), step=env_steps)
            done = batch["next", keys.DONE].squeeze(-1)
            logger.log_scalar("train/episode_success",
                              batch["next", keys.SUCCESS][done].float().mean().item(), step=env_steps)
        if cfg.eval_every_frames and env_steps >= next_eval:
            evaluate()
            next_eval += cfg.eval_every_frames
        if state_path is not None and cfg.checkpoint_every_frames and env_steps >= next_checkpoint:
            with clock.paused():
                save_train_state(state_path, agent, updater, buffer, env_steps=env_steps,
                                 train_s=clock.train_s(), next_eval=next_eval, evals=evals)
            next_checkpoint += cfg.checkpoint_every_frames
    if collector is not None:
        shutdown_collector(collector)
    if not evals or evals[-1]["env_steps"] != env_steps:
        evaluate()
    bar.close()
    wall = clock.train_s()

    if run_dir is not None:
        run_dir = Path(run_dir)
        save_policy(agent, run_dir / POLICY_FILE, task=task, num_cells=agent.actor.num_cells,
                    env_steps=env_steps, success_rate=evals[-1]["success_rate"],
                    action_frame=recipe.env.action_frame)
        # The distance head learns from where the policy really gets: (asked g, reached g′).
        if cfg.goal_pairs_episodes:
            pairs = goal_pairs(run_episodes(eval_env, agent.actor, cfg.goal_pairs_episodes))
            save_goal_pairs(pairs, run_dir / GOAL_PAIRS_FILE)
    env.close()
    eval_env.close()
    return PolicyResult(agent, env_steps, wall, evals)
