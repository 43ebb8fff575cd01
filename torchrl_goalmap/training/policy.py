"""Stage 2: train the goal-conditioned policy with DDPG + HER.

collector (actor + exploration noise) → HER replay buffer → GoalDDPGLoss → Adam → TorchRL's
SoftUpdate, with deterministic evaluation on a separate env.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import SoftUpdate
from tqdm import tqdm

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.collectors.local import make_collector, ships_weights, shutdown_collector
from torchrl_goalmap.config import LossConfig, OptimConfig, Recipe, check_recipe
from torchrl_goalmap.data.buffer_io import load_buffer, save_buffer
from torchrl_goalmap.data.goal_pairs import goal_pairs, save_goal_pairs
from torchrl_goalmap.data.instructions import InstructionSet
from torchrl_goalmap.device import resolve_device
from torchrl_goalmap.envs.goal_env import TaskLike, as_task
from torchrl_goalmap.errors import CheckpointError, TrainingStopped
from torchrl_goalmap.modules.agent import GoalAgent, save_policy
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.record import cpu_model
from torchrl_goalmap.run_files import (
    BC_STATE_FILE,
    BUFFER_FILE,
    CHECKPOINT_DIR,
    GOAL_PAIRS_FILE,
    POLICY_FILE,
    TRAIN_STATE_FILE,
)
from torchrl_goalmap.seeding import Seeds, seed_everything
from torchrl_goalmap.training.factories import (
    GoalMethod,
    InstructionMethod,
    check_collection,
    instruction_keys,
    make_exploration,
    make_logger,
    make_loss,
    make_training_envs,
    reward_range,
)
from torchrl_goalmap.training.optim import adam_implementation
from torchrl_goalmap.training.resume import (
    check_same_seed,
    limits,
    restore_collector,
    restore_resume_state,
    rewind_metrics,
    take_resume_state,
)

__all__ = ["DDPGUpdater", "PolicyResult", "UpdateInfo", "instruction_keys", "train_policy"]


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
    def from_sections(cls, loss: GoalDDPGLoss, optim: OptimConfig, loss_cfg: LossConfig):
        """The updater of a recipe's ``optim`` and ``loss`` sections."""
        return cls(loss, lr_actor=optim.lr_actor, lr_critic=optim.lr_critic, tau=loss_cfg.tau)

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


class StopRequests:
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
    ``progress``: the loop's counters and what the next step depends on (the collector's and
    the evaluation env's state, this process's generators, the metrics files' lengths).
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
    """Restores updater, normaliser and buffer from a checkpoint directory of
    :func:`save_train_state` and returns the rest of its state; every file is read with
    ``weights_only=True``."""
    state = checkpoint.load(path / TRAIN_STATE_FILE, checkpoint.TRAIN_STATE_FORMAT)
    updater.load_state_dict(state["updater"])
    agent.normalizer.load_state_dict(state["normalizer"])
    load_buffer(buffer, path / BUFFER_FILE)
    return {k: v for k, v in state.items() if k not in ("format", "updater", "normalizer")}


@dataclass
class UpdateInfo:
    """What a per-update callback sees: the env steps collected so far, the update's index in
    its cycle, its (detached) losses, and the agent."""

    env_steps: int
    update: int
    loss_actor: torch.Tensor
    loss_value: torch.Tensor
    agent: GoalAgent


def train_policy(
    recipe: Recipe,
    run_dir: str | Path | None = None,
    *,
    instructions: InstructionSet | None = None,
    task: TaskLike | None = None,
    actor=None,
    critic=None,
    logger=None,
    callbacks: Sequence[Callable[[UpdateInfo], None]] = (),
    on_eval: Callable[[dict], None] | None = None,
    evaluate_with: Callable[[GoalAgent], dict] | None = None,
    progress: bool = True,
    resume: bool = False,
) -> PolicyResult:
    """Trains the policy of ``recipe``; writes ``policy.pt`` and ``goal_pairs.pt`` to ``run_dir``.

    A table of contents over the factory floor (:mod:`.factories`): task, envs, agent,
    exploration, loss, updater, buffer, collector, logger, then the loop. Every
    ``checkpoint.every_frames`` env steps the whole training state goes to ``run_dir``;
    ``resume=True`` continues from it.

    ``instructions``: train the end-to-end RL baseline on that instruction set instead
    (:class:`~.factories.InstructionMethod`: the same factories, loop and updates).
    ``task``: a gymnasium goal env of one's own (an id, a :class:`GoalTask` or a callable
    returning the env) instead of the recipe's ``env`` section. ``actor``, ``critic``: network
    factories (``policy.actor``/``policy.critic``). ``logger``: any TorchRL ``Logger`` (default:
    the recipe's ``logger`` section). ``callbacks``: called after every gradient update with an
    :class:`UpdateInfo`. ``evaluate_with(agent)``: extra figures for each evaluation; its time
    is not training time.
    """
    check_recipe(recipe)  # a recipe built or changed in Python is checked as a file's would be
    seeds = Seeds(recipe.seed)
    task = as_task(task if task is not None else recipe.env)
    check_collection(recipe.collector, task)
    device = resolve_device(recipe.device)
    seed_everything(seeds.base)
    ccfg, ecfg = recipe.collector, recipe.evaluation
    method = (
        GoalMethod(task)
        if instructions is None
        else InstructionMethod(task, instructions, recipe.buffer)
    )

    env, eval_env = make_training_envs(task, recipe.env, recipe.policy, seeds, **method.mode)
    agent = method.make_agent(env, recipe.policy, actor, critic).to(device)
    parts = make_exploration(agent, env, recipe.exploration, device, method.encoder)
    loss = make_loss(agent, recipe.loss, recipe.optim, reward_range(recipe.buffer, task))
    updater = DDPGUpdater.from_sections(loss, recipe.optim, recipe.loss)
    buffer = method.make_buffer(recipe.buffer, device)

    # --- resume: everything a stopped run needs to go on where its last checkpoint left it
    state = {"env_steps": 0, "train_s": 0.0, "next_eval": ecfg.every_frames, "evals": []}
    found = checkpoint_dir(run_dir) if run_dir is not None and resume else None
    if found is not None:
        state = load_train_state(found, agent, updater, buffer)
        check_same_seed(state.get("seed"), recipe.seed, found)
        parts.sync(agent)  # the collection policy acts with the restored statistics
    elif resume and run_dir is not None:
        print(
            f"goalmap: no checkpoint in {str(run_dir)!r} yet; training starts from 0 env steps",
            file=sys.stderr,
        )
    evals: list[dict] = state["evals"]
    env_steps, next_eval = state["env_steps"], state["next_eval"]
    remaining = ccfg.total_frames - env_steps
    exact = found is not None and bool(state.get("collector"))
    collector = (
        make_collector(
            env,
            task,
            seeds.collector(env_steps),
            parts.collect,
            ccfg,
            ccfg.total_frames if exact else remaining,  # an exact resume restores its count
            action_frame=recipe.env.action_frame,
            grasped_start=recipe.policy.grasped_start,
            **method.mode,
        )
        if remaining > 0
        else None
    )
    if found is not None:
        if collector is not None:
            restore_collector(collector, state)
        if run_dir is not None and "metrics" in state:
            rewind_metrics(run_dir, state["metrics"])
        print(resume_message(found, env_steps, state, recipe, logger), file=sys.stderr)
    logger = logger if logger is not None else make_logger(recipe.logger, run_dir)
    bar = tqdm(
        total=ccfg.total_frames,
        initial=env_steps,
        desc=f"policy {task.id}",
        unit="step",
        disable=not progress,
    )
    clock = _TrainClock(state["train_s"])

    def evaluate() -> dict:
        with clock.paused():
            metrics = episode_metrics(run_episodes(eval_env, parts.acting, ecfg.train_episodes))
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
                seed=recipe.seed,
                **take_resume_state(collector, ccfg, eval_env, run_dir),
            )

    every = recipe.checkpoint.every_frames if run_dir is not None else 0
    # on multiples of every_frames, however often the run was resumed
    next_checkpoint = (env_steps // every + 1) * every if every else 0
    if found is not None:
        restore_resume_state(eval_env, state)  # last: nothing built after it may draw
    with StopRequests() as stop:
        for batch in collector if collector is not None else ():
            batch = batch.reshape(-1).to(device)  # worker by worker: episodes stay contiguous
            method.store(batch, agent, buffer, loss.in_keys)
            for i in range(recipe.optim.updates_per_batch):
                out = updater.update(buffer.sample())
                for callback in callbacks:
                    callback(UpdateInfo(env_steps, i, out["loss_actor"], out["loss_value"], agent))
            updater.update_targets()
            parts.sync(agent)
            if ships_weights(ccfg):
                collector.update_policy_weights_(parts.collect)
            env_steps += batch.numel()
            bar.update(batch.numel())
            if logger is not None and recipe.optim.updates_per_batch:
                log_cycle(logger, batch, out, env_steps)
            if ecfg.every_frames and env_steps >= next_eval:
                evaluate()
                next_eval += ecfg.every_frames
            if every and env_steps >= next_checkpoint:
                save_checkpoint()
                next_checkpoint += every
            if stop.signum is not None:
                break
    if stop.signum is not None and run_dir is not None:
        save_checkpoint()  # before the collector shuts down: its workers' state goes in too
    if collector is not None:
        shutdown_collector(collector)
    if stop.signum is not None:
        bar.close()
        env.close()
        eval_env.close()
        raise TrainingStopped(stop.signum, env_steps, run_dir is not None)
    if not evals or evals[-1]["env_steps"] != env_steps:
        evaluate()
    bar.close()
    if run_dir is not None:
        finish(run_dir, agent, method, recipe, env_steps, evals, eval_env, parts.acting)
    env.close()
    eval_env.close()
    return PolicyResult(agent, env_steps, clock.train_s(), evals)


def check_resume_seed(run_dir: str | Path, seed: int) -> None:
    """:func:`check_same_seed` against the checkpoints already in ``run_dir``, before anything
    in it is written (the CLI calls it ahead of writing the run's recipe)."""
    found = checkpoint_dir(run_dir)
    paths = [found / TRAIN_STATE_FILE] if found is not None else []
    if (Path(run_dir) / CHECKPOINT_DIR / BC_STATE_FILE).exists():
        paths.append(Path(run_dir) / CHECKPOINT_DIR / BC_STATE_FILE)
    for path in paths:
        state = checkpoint.read(path)
        check_same_seed(state.get("seed") if isinstance(state, dict) else None, seed, path.parent)


def resume_message(found: Path, env_steps: int, state: dict, recipe: Recipe, logger) -> str:
    """One line: where the run resumes, and whether it goes on to the bit."""
    backend = recipe.logger.backend if logger is None else None
    why = [state["inexact"]] if state.get("inexact") else []
    why += limits(recipe.collector, backend)
    if not state.get("collector") and not why:
        why.append("the checkpoint holds no collector state")
    head = f"goalmap: resuming from {str(found)!r} at {env_steps} env steps"
    if why:
        return f"{head}; not to the bit: {'; '.join(dict.fromkeys(why))}"
    return f"{head}, to the bit (as if never stopped)"


def log_cycle(logger, batch: TensorDictBase, out: dict, env_steps: int) -> None:
    """An update cycle's last losses and the success of the episodes it collected."""
    logger.log_scalar("loss/actor", out["loss_actor"].item(), step=env_steps)
    logger.log_scalar("loss/critic", out["loss_value"].item(), step=env_steps)
    done = batch["next", keys.DONE].squeeze(-1)
    logger.log_scalar(
        "train/episode_success",
        batch["next", keys.SUCCESS][done].float().mean().item(),
        step=env_steps,
    )


def finish(run_dir, agent, method, recipe: Recipe, env_steps, evals, eval_env, acting) -> None:
    """The run's ``policy.pt`` and, for stage 2, the (asked g, reached g′) pairs the distance
    head learns from: where the policy really gets."""
    run_dir = Path(run_dir)
    save_policy(
        agent,
        run_dir / POLICY_FILE,
        task=method.task.id,
        num_cells=agent.actor.num_cells,
        env_steps=env_steps,
        success_rate=evals[-1]["success_rate"],
        action_frame=recipe.env.action_frame,
        inputs=method.inputs,
    )
    if recipe.evaluation.goal_pairs_episodes and method.writes_goal_pairs:
        pairs = goal_pairs(run_episodes(eval_env, acting, recipe.evaluation.goal_pairs_episodes))
        save_goal_pairs(pairs, run_dir / GOAL_PAIRS_FILE)
