"""Stage 2: train the goal-conditioned policy with DDPG + HER.

collector (actor + exploration noise) → HER replay buffer → GoalDDPGLoss → Adam → TorchRL's
SoftUpdate, with deterministic evaluation on a separate env.
"""

from __future__ import annotations

import copy
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.objectives import SoftUpdate
from tqdm import tqdm

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.assets import zoo_path
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.collectors.local import make_collector, ships_weights, shutdown_collector
from torchrl_goalmap.config import Recipe, check_recipe
from torchrl_goalmap.data.buffer_io import load_buffer, save_buffer
from torchrl_goalmap.data.goal_pairs import goal_pairs, save_goal_pairs
from torchrl_goalmap.data.her import (
    SparseGoalReward,
    make_her_buffer,
    make_plain_buffer,
    stored_keys,
)
from torchrl_goalmap.data.instructions import InstructionSet
from torchrl_goalmap.device import resolve_device
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.errors import CheckpointError, TrainingStopped
from torchrl_goalmap.modules.agent import (
    GoalAgent,
    load_policy,
    make_agent,
    make_instruction_agent,
    save_policy,
)
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.modules.normalizer import NormalizerSnapshot
from torchrl_goalmap.modules.precision import hidden_dtype
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.record import cpu_model, make_logger
from torchrl_goalmap.run_files import (
    BUFFER_FILE,
    CHECKPOINT_DIR,
    GOAL_PAIRS_FILE,
    POLICY_FILE,
    TRAIN_STATE_FILE,
)
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.tasks import EPISODE_STEPS
from torchrl_goalmap.training.optim import adam_implementation


@dataclass
class PolicyResult:
    agent: GoalAgent
    env_steps: int
    wall_time_s: float
    evals: list[dict]


class DDPGUpdater:
    """One DDPG update step and the soft target update, with a state dict.

    One Adam steps both networks: a single parameter group when the two learning rates agree
    (one fused kernel per step), else one group per network. The arithmetic is that of an Adam
    per network; one optimiser saves its per-step overhead.
    """

    def __init__(self, loss: GoalDDPGLoss, *, lr_actor: float, lr_critic: float, tau: float):
        self.loss = loss
        # The networks' parameter TensorDicts also hold the action-box buffers: Adam would skip
        # them at every step.
        actor, critic = ([t for t in ts if t.requires_grad] for ts in self._network_tensors())
        self._adam_impl = adam_implementation(actor + critic)
        groups = (
            [{"params": actor + critic, "lr": lr_actor}]
            if lr_actor == lr_critic
            else [{"params": actor, "lr": lr_actor}, {"params": critic, "lr": lr_critic}]
        )
        self.optim = torch.optim.Adam(groups, **self._adam_impl)
        self.target_update = SoftUpdate(loss, tau=tau)

    @classmethod
    def from_recipe(cls, loss: GoalDDPGLoss, recipe: Recipe) -> DDPGUpdater:
        """The updater of a recipe's ``optim`` and ``loss`` sections."""
        return cls(
            loss,
            lr_actor=recipe.optim.lr_actor,
            lr_critic=recipe.optim.lr_critic,
            tau=recipe.loss.tau,
        )

    def update(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        """One update on ``batch``; its ``loss_actor`` and ``loss_value``, detached."""
        out = self.loss(batch)
        loss_actor, loss_value = out["loss_actor"], out["loss_value"]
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
        buffers included)."""
        return (
            list(self.loss.actor_network_params.values(True, True)),
            list(self.loss.value_network_params.values(True, True)),
        )

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """The loss and the optimiser of a state saved by this updater; a state of another
        shape (other networks, another optimiser layout) is a ``CheckpointError``."""
        if set(state) != {"loss", "optim"}:
            raise CheckpointError(
                f"the saved updater state holds {sorted(state)}; expected "
                f"'loss' and 'optim' (a train state of this library version)"
            )
        try:
            self.loss.load_state_dict(state["loss"])
            self.optim.load_state_dict(state["optim"])
        except (RuntimeError, ValueError, KeyError) as err:
            raise CheckpointError(
                f"the saved updater state does not fit these networks: {str(err).splitlines()[0]}"
            ) from None


class _StopRequests:
    """Turns SIGINT and SIGTERM into a request that the loop honours at the end of an update
    cycle, where state, buffer and progress agree and a checkpoint can be written."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._request)
        return self

    def _request(self, signum, frame):
        self.signum = signum

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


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


def save_train_state(run_dir: Path, agent: GoalAgent, updater: DDPGUpdater, buffer, **progress):
    """The whole training state as one checkpoint directory, switched in by renames.

    The new checkpoint is written to a directory of its own; then the current one is renamed
    aside, the new one into its place, and the old one removed. A stop at any moment leaves a
    whole checkpoint — ``checkpoint/`` or, between the two renames, ``checkpoint.old/`` — whose
    state, buffer, normaliser and progress agree (:func:`checkpoint_dir` finds it).
    """
    run_dir = Path(run_dir)
    new = run_dir / f"{CHECKPOINT_DIR}.new-{os.getpid()}"
    shutil.rmtree(new, ignore_errors=True)
    new.mkdir(parents=True)
    save_buffer(buffer, new / BUFFER_FILE)
    checkpoint.save(
        {
            "format": checkpoint.TRAIN_STATE_FORMAT,
            "updater": updater.state_dict(),
            "normalizer": agent.normalizer.state_dict(),
            "torch_rng": torch.get_rng_state(),
            **progress,
        },
        new / TRAIN_STATE_FILE,
    )
    current, old = run_dir / CHECKPOINT_DIR, run_dir / f"{CHECKPOINT_DIR}.old"
    if current.exists():
        shutil.rmtree(old, ignore_errors=True)
        current.rename(old)
    new.rename(current)
    shutil.rmtree(old, ignore_errors=True)


def checkpoint_dir(run_dir: Path) -> Path | None:
    """The run's last whole checkpoint, or ``None``."""
    for name in (CHECKPOINT_DIR, f"{CHECKPOINT_DIR}.old"):
        path = Path(run_dir) / name
        if (path / TRAIN_STATE_FILE).exists() and (path / BUFFER_FILE).exists():
            return path
    return None


def load_train_state(path: Path, agent: GoalAgent, updater: DDPGUpdater, buffer) -> dict:
    """Restores a checkpoint directory of :func:`save_train_state`; every file is read with
    ``weights_only=True``."""
    state = checkpoint.load(path / TRAIN_STATE_FILE, checkpoint.TRAIN_STATE_FORMAT)
    updater.load_state_dict(state["updater"])
    agent.normalizer.load_state_dict(state["normalizer"])
    load_buffer(buffer, path / BUFFER_FILE)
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
    instructions: InstructionSet | None = None,
    on_eval: Callable[[dict], None] | None = None,
    evaluate_with: Callable[[GoalAgent], dict] | None = None,
    progress: bool = True,
    resume: bool = False,
) -> PolicyResult:
    """Trains the policy of ``recipe``; writes ``policy.pt`` and ``goal_pairs.pt`` to ``run_dir``.

    Every ``checkpoint.every_frames`` env steps the whole training state (networks,
    targets, optimisers, normaliser, replay buffer, evaluations) goes to ``run_dir``;
    ``resume=True`` continues from it.

    ``instructions``: train the end-to-end RL baseline on that instruction set instead — the same
    loop, collectors, exploration, networks, loss and updates, but the envs run in instruction
    mode (each episode's goal is the demonstrated g* of a drawn instruction, hidden from the
    networks), the networks read ``(observation, instruction_embedding)``
    (:func:`make_instruction_agent`), and the replay buffer is a plain one: nothing to relabel
    without a goal input. Its reward is the env's sparse reward against g* at
    ``buffer.reward_threshold``, computed before g* is dropped from the batch.

    ``evaluate_with(agent)``: extra figures for each evaluation (the data-efficiency benchmark
    runs the whole instruction pipeline there); its time is not training time.
    """
    pcfg, ccfg, bcfg = recipe.policy, recipe.collector, recipe.buffer
    ocfg, lcfg, ecfg = recipe.optim, recipe.loss, recipe.evaluation
    check_recipe(recipe)  # a recipe built or changed in Python is checked as a file's would be
    update_dtype = hidden_dtype(ocfg.precision)
    device = resolve_device(recipe.device)
    seed_everything(recipe.seed)
    task = recipe.env.task

    baseline = instructions is not None
    mode = {"instructions": instructions} if baseline else {}

    # --- environments: one for training, one for deterministic evaluation
    env = make_env(
        task,
        seed=recipe.seed,
        action_frame=recipe.env.action_frame,
        grasped_start=pcfg.grasped_start,
        **mode,
    )
    eval_env = make_env(
        task,
        seed=recipe.seed + 10_000,
        action_frame=recipe.env.action_frame,
        instruction_order="cycle",
        **mode,
    )

    # --- agent; the collection policy normalises with a snapshot it can ship to workers.
    # The baseline's encoder (fixed: one-hot, numeric or the language prior) runs ahead of it.
    if baseline:
        agent = make_instruction_agent(env, instructions.embedding_dim, pcfg.num_cells)
        if pcfg.init_from:
            load_instruction_agent(agent, pcfg.init_from, task)
        encoder = [instructions.make_encoder()]
    else:
        agent = make_agent(env, pcfg.num_cells)
        if pcfg.init_from:
            agent = load_initial_policy(pcfg.init_from, env, task)
        encoder = []
    agent.to(device)
    snapshot = NormalizerSnapshot(agent.normalizer)
    exploration = TensorDictSequential(
        *encoder,
        agent.actor.collection_copy(snapshot),
        GaussianEpsilonNoise(
            env.action_spec, recipe.exploration.noise_std, recipe.exploration.random_eps
        ),
    ).to(device)
    # Envs and collectors run on CPU: off a CPU learner, they act with a CPU copy of the
    # exploration policy, refreshed after each update cycle (it then also runs the evaluations).
    collect = exploration if device.type == "cpu" else copy.deepcopy(exploration).to("cpu")
    if collect is exploration:
        acting = TensorDictSequential(*encoder, agent.actor) if baseline else agent.actor
    else:
        acting = collect  # its noise is off in deterministic episodes

    # --- loss, optimisers, target updates
    loss = GoalDDPGLoss(
        agent.actor,
        agent.critic,
        gamma=lcfg.gamma,
        action_l2=lcfg.action_l2,
        hidden_dtype=update_dtype,
    )
    updater = DDPGUpdater.from_recipe(loss, recipe)

    # --- replay buffer: with hindsight relabelling, or a plain one for the baseline
    capacity = max(EPISODE_STEPS, bcfg.size // EPISODE_STEPS * EPISODE_STEPS)
    if baseline:
        buffer = make_plain_buffer(capacity, bcfg.batch_size, device=device)
        reward_fn = SparseGoalReward(bcfg.reward_threshold, goal_key=keys.TARGET_GOAL)
    else:
        buffer = make_her_buffer(
            capacity,
            bcfg.batch_size,
            her_ratio=bcfg.her_ratio,
            strategy=bcfg.her_strategy,
            reward_threshold=bcfg.reward_threshold,
            device=device,
        )

    # --- resume: everything a stopped run needs to go on where its last checkpoint left it
    progress_state = {"env_steps": 0, "train_s": 0.0, "next_eval": ecfg.every_frames, "evals": []}
    found = checkpoint_dir(run_dir) if run_dir is not None and resume else None
    if found is not None:
        progress_state = load_train_state(found, agent, updater, buffer)
    elif resume and run_dir is not None:
        print(
            f"goalmap: no checkpoint in {str(run_dir)!r} yet; training starts from 0 env steps",
            file=sys.stderr,
        )
    evals: list[dict] = progress_state["evals"]
    env_steps, next_eval = progress_state["env_steps"], progress_state["next_eval"]
    remaining = ccfg.total_frames - env_steps

    # --- collector
    collector = (
        make_collector(
            env,
            task,
            recipe.seed + env_steps,
            collect,
            ccfg,
            remaining,
            action_frame=recipe.env.action_frame,
            grasped_start=pcfg.grasped_start,
            **mode,
        )
        if remaining > 0
        else None
    )

    logger = (
        make_logger(recipe.logger.backend, run_dir, "policy", recipe.logger.project)
        if run_dir is not None
        else None
    )
    bar = tqdm(
        total=ccfg.total_frames,
        initial=env_steps,
        desc=f"policy {task}",
        unit="step",
        disable=not progress,
    )
    clock = _TrainClock(progress_state["train_s"])

    def evaluate() -> dict:
        with clock.paused():
            metrics = episode_metrics(run_episodes(eval_env, acting, ecfg.train_episodes))
            if evaluate_with is not None:
                metrics.update(evaluate_with(agent))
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

    def save_checkpoint() -> None:
        with clock.paused():
            save_train_state(
                run_dir,
                agent,
                updater,
                buffer,
                env_steps=env_steps,
                train_s=clock.train_s(),
                next_eval=next_eval,
                evals=evals,
            )

    next_checkpoint = env_steps + recipe.checkpoint.every_frames
    keep = None
    with _StopRequests() as stop:
        for batch in collector if collector is not None else ():
            batch = batch.reshape(-1).to(device)  # worker by worker: episodes stay contiguous
            if baseline:
                batch["next", keys.REWARD] = reward_fn(batch)
                # An episode keeps its instruction: the next state's embedding is this one's (the
                # encoder ran on the state the actor acted in, not on the next one).
                batch["next", keys.INSTRUCTION_EMBEDDING] = batch[keys.INSTRUCTION_EMBEDDING]
                agent.normalizer.update(batch[keys.OBSERVATION], batch[keys.INSTRUCTION_EMBEDDING])
                keep = keep or instruction_keys(batch, loss.in_keys)
            else:
                agent.normalizer.update(
                    batch[keys.OBSERVATION], batch[keys.GOAL], batch[keys.NEXT_ACHIEVED_GOAL]
                )
                keep = keep or stored_keys(batch, loss.in_keys, buffer)
            buffer.extend(batch.select(*keep))
            for _ in range(ocfg.updates_per_batch):
                out = updater.update(buffer.sample())
            updater.update_targets()
            snapshot.sync_from(agent.normalizer)
            if collect is not exploration:
                TensorDict.from_module(collect).data.update_(
                    TensorDict.from_module(exploration).data
                )
            if ships_weights(ccfg):
                collector.update_policy_weights_(collect)
            env_steps += batch.numel()
            bar.update(batch.numel())
            if logger is not None and ocfg.updates_per_batch:
                logger.log_scalar("loss/actor", out["loss_actor"].item(), step=env_steps)
                logger.log_scalar("loss/critic", out["loss_value"].item(), step=env_steps)
                done = batch["next", keys.DONE].squeeze(-1)
                logger.log_scalar(
                    "train/episode_success",
                    batch["next", keys.SUCCESS][done].float().mean().item(),
                    step=env_steps,
                )
            if ecfg.every_frames and env_steps >= next_eval:
                evaluate()
                next_eval += ecfg.every_frames
            if (
                run_dir is not None
                and recipe.checkpoint.every_frames
                and env_steps >= next_checkpoint
            ):
                save_checkpoint()
                next_checkpoint += recipe.checkpoint.every_frames
            if stop.signum is not None:
                break
    if stop.signum is not None:
        if collector is not None:
            shutdown_collector(collector)
        bar.close()
        if run_dir is not None:
            save_checkpoint()
        env.close()
        eval_env.close()
        raise TrainingStopped(stop.signum, env_steps, run_dir is not None)
    if collector is not None:
        shutdown_collector(collector)
    if not evals or evals[-1]["env_steps"] != env_steps:
        evaluate()
    bar.close()
    wall = clock.train_s()

    if run_dir is not None:
        run_dir = Path(run_dir)
        save_policy(
            agent,
            run_dir / POLICY_FILE,
            task=task,
            num_cells=agent.actor.num_cells,
            env_steps=env_steps,
            success_rate=evals[-1]["success_rate"],
            action_frame=recipe.env.action_frame,
            inputs="instruction" if baseline else "goal",
        )
        # The distance head learns from where the policy really gets: (asked g, reached g′).
        if ecfg.goal_pairs_episodes and not baseline:
            pairs = goal_pairs(run_episodes(eval_env, acting, ecfg.goal_pairs_episodes))
            save_goal_pairs(pairs, run_dir / GOAL_PAIRS_FILE)
    env.close()
    eval_env.close()
    return PolicyResult(agent, env_steps, wall, evals)


def instruction_keys(batch: TensorDictBase, loss_keys) -> list:
    """What the baseline's buffer stores: only what its loss reads. The demonstrated goal
    (``target_goal``) and every goal-space key stay out, so no network can ever read them."""
    wanted = [k[0] if isinstance(k, tuple) and len(k) == 1 else k for k in loss_keys]
    present = set(batch.keys(True, True))
    keep = [k for k in dict.fromkeys(wanted) if k in present]
    leaks = [
        k
        for k in keep
        if (k[-1] if isinstance(k, tuple) else k)
        in (keys.TARGET_GOAL, keys.GOAL, keys.ACHIEVED_GOAL)
    ]
    if leaks:
        raise ValueError(f"the baseline's loss reads goal keys {leaks}; it must read instructions")
    return keep


def load_instruction_agent(agent: GoalAgent, path, task: str) -> None:
    """Loads a baseline's ``policy.pt`` into ``agent`` (retraining from set-A weights)."""
    state = checkpoint.load(path, checkpoint.POLICY_FORMAT)
    if state["task"] != task or state.get("info", {}).get("inputs") != "instruction":
        raise CheckpointError(f"policy {str(path)!r} is not an instruction baseline for {task!r}")
    try:
        agent.actor.load_state_dict(state["actor"])
        agent.critic.load_state_dict(state["critic"])
        agent.normalizer.load_state_dict(state["normalizer"])
    except (RuntimeError, ValueError, KeyError) as err:
        raise CheckpointError(
            f"policy {str(path)!r} does not fit: {str(err).splitlines()[0]}"
        ) from None
