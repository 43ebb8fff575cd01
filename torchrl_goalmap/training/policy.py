"""Stage 2's training loop over built parts: collector (actor + exploration noise) → replay
buffer (HER for goals) → the ``loss.kind`` loss → Adam → TorchRL's SoftUpdate, with deterministic
evaluation on a separate env, checkpoints and stop requests.

The parts come from the factory floor (:mod:`.factories`); the recipe-level composition is
:func:`torchrl_goalmap.workflows.train.train_policy`.
"""

from __future__ import annotations

import copy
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

from torchrl_goalmap import keys
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.collectors.local import ships_weights, shutdown_collector
from torchrl_goalmap.config import CollectorConfig, EvaluationConfig, LossConfig, OptimConfig
from torchrl_goalmap.data.goal_pairs import goal_pairs, save_goal_pairs
from torchrl_goalmap.envs.guard import env_report
from torchrl_goalmap.errors import CheckpointError, RunFailed, TrainingStopped
from torchrl_goalmap.modules.agent import GoalAgent, save_policy
from torchrl_goalmap.modules.precision import hidden_dtype
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.objectives.off_policy import ACTOR_DELAY, critic_loss_key
from torchrl_goalmap.record import commit, cpu_model
from torchrl_goalmap.run_files import GOAL_PAIRS_FILE, POLICY_FILE
from torchrl_goalmap.training.checkpointer import FORMATS, RunCheckpoint, check_same_seed
from torchrl_goalmap.training.optim import adam_implementation
from torchrl_goalmap.training.resume import RunParts, limits

__all__ = [
    "Updater",
    "PolicyLoop",
    "PolicyResult",
    "UpdateInfo",
]


@dataclass
class PolicyResult:
    agent: GoalAgent
    env_steps: int
    wall_time_s: float
    evals: list[dict]


class Updater:
    """One update of stage 2's loss (any ``loss.kind``) and the soft target update, with a
    state dict.

    One Adam steps every trained tensor of the loss: a single parameter group when the two
    learning rates agree (one fused kernel per step), else the actor's group (with the
    entropy temperature of the SAC family) and the critics'. The arithmetic is that of an Adam
    per network; one optimiser saves its per-step overhead. One backward over the summed losses
    is exact: each of TorchRL's losses reaches only its own tensors' gradients (the actor loss
    reads the critics detached, the critic loss detached actions). ``actor_delay``: the actor's
    loss joins one update in that many (TD3's). ``autocast``: a dtype the whole loss runs under
    (the losses other than DDPG, which runs its hidden layers in it itself).
    """

    def __init__(
        self,
        loss,
        *,
        lr_actor: float,
        lr_critic: float,
        tau: float,
        actor_delay: int = 1,
        autocast: torch.dtype | None = None,
    ):
        self.loss, self.actor_delay, self.autocast = loss, actor_delay, autocast
        self.updates = 0
        actor, critic, other = self._trained_tensors()
        self._adam_impl = adam_implementation(actor + critic + other)
        # two groups whatever the rates, so that a resume whose recipe changes a rate loads
        # the saved state into the same layout and then takes the recipe's rates
        self._lrs = (lr_actor, lr_critic)
        groups = [
            {"params": actor + other, "lr": lr_actor},
            {"params": critic, "lr": lr_critic},
        ]
        self.optim = torch.optim.Adam(groups, **self._adam_impl)
        # CrossQ keeps no target networks: nothing to update
        self.target_update = (
            SoftUpdate(loss, tau=tau)
            if any(name.startswith("target_") for name, _ in loss.named_buffers())
            or any(name.startswith("target_") for name, _ in loss.named_parameters())
            else None
        )

    @classmethod
    def from_sections(cls, loss, optim: OptimConfig, loss_cfg: LossConfig):
        """The updater of a recipe's ``optim`` and ``loss`` sections."""
        return cls(
            loss,
            lr_actor=optim.lr_actor,
            lr_critic=optim.lr_critic,
            tau=loss_cfg.tau,
            actor_delay=ACTOR_DELAY.get(loss_cfg.kind, 1),
            autocast=None if isinstance(loss, GoalDDPGLoss) else hidden_dtype(optim.precision),
        )

    def update(self, batch: TensorDict) -> dict[str, torch.Tensor]:
        """One update on ``batch``; its ``loss_actor`` and ``loss_value`` (the critics'),
        detached, and the temperature's ``loss_alpha`` where the loss has one."""
        h = self.autocast
        with torch.autocast(batch.device.type, dtype=h or torch.bfloat16, enabled=h is not None):
            out = self.loss(batch)
        critic_key = critic_loss_key(out)
        terms = {k: out[k].float() for k in out.keys() if k.startswith("loss_")}
        if self.updates % self.actor_delay:
            del terms["loss_actor"]
        sum(terms.values()).backward()
        self.optim.step()
        self.optim.zero_grad(set_to_none=True)
        self.updates += 1
        report = {"loss_actor": out["loss_actor"].detach(), "loss_value": out[critic_key].detach()}
        if "loss_alpha" in terms:
            report["loss_alpha"] = out["loss_alpha"].detach()
        return report

    def update_targets(self) -> None:
        if self.target_update is not None:
            self.target_update.step()

    def _trained_tensors(self) -> tuple[list, list, list]:
        """The tensors Adam steps: the actor's, the critics', and the rest (the SAC family's
        log-temperature). The networks' parameter TensorDicts also hold the action-box buffers,
        which do not require grad: Adam would skip them at every step."""
        loss = self.loss
        critic_params = getattr(loss, "qvalue_network_params", None)
        if critic_params is None:  # DDPG's one critic
            critic_params = loss.value_network_params
        actor = [t for t in loss.actor_network_params.values(True, True) if t.requires_grad]
        critic = [t for t in critic_params.values(True, True) if t.requires_grad]
        seen = {id(t) for t in actor + critic}
        other = [p for p in loss.parameters() if p.requires_grad and id(p) not in seen]
        return actor, critic, other

    def critic_state(self) -> dict:
        """The trained critic as the agent's critic module holds it: DDPG trains the module's
        own parameters; an ensemble (TD3, the SAC family) is expanded copies, of which the first
        is returned."""
        loss = self.loss
        params = getattr(loss, "qvalue_network_params", None)
        if params is None:
            return loss.value_network.state_dict()
        first = params.data[0] if params.batch_size and params.batch_size[0] > 1 else params.data
        module = copy.deepcopy(loss.qvalue_network)
        first.to_module(module)
        return module.state_dict()

    def state_dict(self) -> dict:
        return {
            "loss": self.loss.state_dict(),
            "optim": self.optim.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """The loss and the optimiser of a state saved by this updater; a state of another
        shape (other networks, another optimiser layout) is a ``CheckpointError``."""
        if not {"loss", "optim"} <= set(state) <= {"loss", "optim", "updates"}:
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
        # the moments are the run's; the rates are the recipe's (torch restores the saved ones)
        for group, lr in zip(self.optim.param_groups, self._lrs, strict=True):
            group["lr"] = lr
        self.updates = state.get("updates", 0)


def non_finite_parameters(updater: Updater) -> str:
    """The names of the loss's trained tensors that hold a non-finite value ('' when none)."""
    bad = [
        name
        for name, p in updater.loss.named_parameters()
        if p.requires_grad and not bool(torch.isfinite(p).all())
    ]
    return ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")


def shutdown_quietly(collector) -> None:
    """Shuts a collector down after a failure; a collector that fails to shut down (its
    worker is what failed) does not hide the failure."""
    if collector is None:
        return
    try:
        shutdown_collector(collector)
    except Exception:  # noqa: BLE001, S110 - the first failure is the one to report
        pass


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


@dataclass
class UpdateInfo:
    """What a per-update callback sees: the env steps collected so far, the update's index in
    its cycle, its (detached) losses, and the agent."""

    env_steps: int
    update: int
    loss_actor: torch.Tensor
    loss_value: torch.Tensor
    agent: GoalAgent


class PolicyLoop:
    """Stage 2's loop over built parts: each collected batch is stored, followed by
    ``updates_per_batch`` updates, a target update and the collection policy's sync; every
    ``evaluation.every_frames`` env steps an evaluation, every ``checkpoint_every`` (with
    ``checkpoints``) a checkpoint, on multiples however often the run was resumed. A SIGINT or
    SIGTERM ends it at the end of an update cycle, with a checkpoint, as
    :class:`TrainingStopped`.

    ``state``: where it starts (:func:`~.resume.start_state`); ``checkpoints``: where its
    checkpoints go (``None``: none are saved). ``callbacks``: called after every
    update with an :class:`UpdateInfo`; ``on_eval``: with each evaluation's record;
    ``evaluate_with(agent)``: extra figures per evaluation, whose time is not training time.
    """

    def __init__(
        self,
        method,
        agent: GoalAgent,
        parts,
        updater: Updater,
        buffer,
        eval_env,
        *,
        collector_cfg: CollectorConfig,
        evaluation: EvaluationConfig,
        updates_per_batch: int,
        device: torch.device,
        state: dict,
        checkpoints: RunCheckpoint | None = None,
        checkpoint_every: int = 0,
        seed: int = 0,
        logger=None,
        callbacks: Sequence[Callable[[UpdateInfo], None]] = (),
        on_eval: Callable[[dict], None] | None = None,
        evaluate_with: Callable[[GoalAgent], dict] | None = None,
        progress: bool = True,
        threads=None,
        env_reports: str | Path | None = None,
    ):
        self.method, self.agent, self.parts = method, agent, parts
        self.threads = threads
        self.updater, self.buffer, self.eval_env = updater, buffer, eval_env
        self.collector_cfg, self.evaluation = collector_cfg, evaluation
        self.updates_per_batch, self.device = updates_per_batch, device
        self.seed, self.logger = seed, logger
        self.callbacks, self.on_eval, self.evaluate_with = tuple(callbacks), on_eval, evaluate_with
        self.start = state
        self.evals: list[dict] = state["evals"]
        self.env_steps, self.next_eval = state["env_steps"], state["next_eval"]
        self.clock = _TrainClock(state["train_s"])
        self.commit = commit()  # the library's checkout that trains from here on
        self.checkpoints = checkpoints
        self.run_parts = RunParts(updater, agent.normalizer, buffer, eval_env, collector_cfg)
        self.every = checkpoint_every if checkpoints is not None else 0
        self.next_checkpoint = (self.env_steps // self.every + 1) * self.every if self.every else 0
        self.collector = None
        self.env_reports = env_reports
        # the env steps of the last checkpoint: the resumed one's, until this run saves one
        self.saved_at = self.env_steps if checkpoints is not None and self.env_steps else None
        self.bar = tqdm(
            total=collector_cfg.total_frames,
            initial=self.env_steps,
            desc=f"{'policy' if method.writes_goal_pairs else 'RL baseline'} {method.task.id}",
            unit="step",
            disable=None if progress else True,  # None: shown on a terminal only
        )

    def run(self, collector) -> PolicyResult:
        """Trains until ``collector`` (``None``: nothing left to collect) is done; shuts it
        down; evaluates at the last env step where no evaluation ran yet."""
        self.collector = collector
        if self.threads is not None:
            self.threads.refresh()  # says the learner's threads as training starts
        try:
            return self._run(collector)
        except RunFailed:
            shutdown_quietly(collector)
            raise
        except Exception as err:
            shutdown_quietly(collector)
            found = env_report(err, self.env_reports)
            if found is None:
                raise
            summary, report = found
            where = f"while collecting or evaluating after {self.env_steps} env steps"
            raise RunFailed(summary, where, self.last_checkpoint(), report) from None

    def last_checkpoint(self) -> tuple[str, int] | None:
        """``(path, env steps)`` of the run's last whole checkpoint, if it has one."""
        found = self.checkpoints.latest() if self.checkpoints is not None else None
        return None if found is None or self.saved_at is None else (str(found), self.saved_at)

    def _check_finite(self, batch, out) -> None:
        """Stops the run on a non-finite action collected, loss or parameter, before anything
        of this cycle is saved."""
        what = None
        if not bool(torch.isfinite(batch[keys.ACTION]).all()):
            what = "action (collected by the policy)"
        elif out is not None and not all(bool(torch.isfinite(v).all()) for v in out.values()):
            what = "loss (" + ", ".join(k for k, v in out.items() if not torch.isfinite(v)) + ")"
        else:
            bad = non_finite_parameters(self.updater)
            what = f"parameter ({bad})" if bad else None
        if what is not None:
            raise RunFailed(
                f"a non-finite {what}",
                f"in the update cycle ending at {self.env_steps} env steps",
                self.last_checkpoint(),
                note="nothing non-finite was saved",
            )

    def _run(self, collector) -> PolicyResult:
        loss_keys = self.updater.loss.in_keys
        with StopRequests() as stop:
            for batch in collector if collector is not None else ():
                batch = batch.reshape(-1).to(self.device)  # worker by worker: episodes whole
                self.method.store(batch, self.agent, self.buffer, loss_keys)
                out = None
                for i in range(self.updates_per_batch):
                    out = self.updater.update(self.buffer.sample())
                    if self.callbacks:
                        info = UpdateInfo(
                            self.env_steps, i, out["loss_actor"], out["loss_value"], self.agent
                        )
                        for callback in self.callbacks:
                            callback(info)
                self.updater.update_targets()
                self.parts.sync(self.agent, self.env_steps + batch.numel())
                if ships_weights(self.collector_cfg):
                    collector.update_policy_weights_(self.parts.collect)
                self.env_steps += batch.numel()
                self._check_finite(batch, out)
                self.bar.update(batch.numel())
                if self.threads is not None:
                    self.threads.refresh()  # another run started or ended: a new share
                if self.logger is not None and self.updates_per_batch:
                    log_cycle(self.logger, batch, out, self.env_steps)
                if self.evaluation.every_frames and self.env_steps >= self.next_eval:
                    self.evaluate()
                    self.next_eval += self.evaluation.every_frames
                if self.every and self.env_steps >= self.next_checkpoint:
                    self.save_checkpoint()
                    self.next_checkpoint += self.every
                if stop.signum is not None:
                    break
        if stop.signum is not None and self.checkpoints is not None:
            self.save_checkpoint()  # before the collector shuts down: its workers' state too
        if collector is not None:
            shutdown_collector(collector)
        if stop.signum is not None:
            self.bar.close()
            raise TrainingStopped(stop.signum, self.env_steps, self.checkpoints is not None)
        if not self.evals or self.evals[-1]["env_steps"] != self.env_steps:
            self.evaluate()
        self.bar.close()
        return PolicyResult(self.agent, self.env_steps, self.clock.train_s(), self.evals)

    def evaluate(self) -> dict:
        """Deterministic episodes on the evaluation env; their time is not training time."""
        with self.clock.paused():
            episodes = run_episodes(
                self.eval_env, self.parts.acting, self.evaluation.train_episodes
            )
            metrics = episode_metrics(episodes)
            if self.evaluate_with is not None:
                metrics.update(self.evaluate_with(self.agent))
        # wall_s counts training (collection + updates), not the evaluations themselves; cpu
        # and commit name the machine and the library's code that ran it (a resumed run may
        # span machines and commits)
        record = {
            "env_steps": self.env_steps,
            "wall_s": self.clock.train_s(),
            "cpu": cpu_model(),
            "commit": self.commit,
            **metrics,
        }
        self.evals.append(record)
        if self.logger is not None:
            self.logger.log_scalar(
                "eval/success_rate", metrics["success_rate"], step=self.env_steps
            )
        if self.on_eval is not None:
            self.on_eval(record)
        self.bar.set_postfix(success=f"{metrics['success_rate']:.2f}")
        return record

    def restore(self, collector, logger_backend: str | None) -> None:
        """Fills the parts from the checkpoint ``state`` came from
        (:meth:`~.resume.RunParts.restore`) and says, in one line, where the run resumes and
        whether to the bit (``logger_backend``: the recipe's, or ``None`` for a logger handed
        in)."""

        def sync(env_steps: int):  # the collection policy acts with the restored statistics
            self.parts.sync(self.agent, env_steps)
            return self.parts.collect

        state = self.start
        self.run_parts.restore(self.checkpoints, state, collector, sync)
        threads = self.threads.threads if self.threads is not None else None
        message = resume_message(
            state["resumed_from"],
            state["env_steps"],
            state,
            self.collector_cfg,
            logger_backend,
            threads,
        )
        print(message, file=sys.stderr)

    def save_checkpoint(self) -> None:
        self.saved_at = self.env_steps
        with self.clock.paused():
            self.run_parts.save(
                self.checkpoints,
                {
                    "env_steps": self.env_steps,
                    "train_s": self.clock.train_s(),
                    "next_eval": self.next_eval,
                    "evals": self.evals,
                    "seed": self.seed,
                    "threads": torch.get_num_threads(),
                },
                self.collector,
            )


def check_resume_seed(run_dir: str | Path, seed: int) -> None:
    """:func:`check_same_seed` against the checkpoints already in ``run_dir`` (policy training's
    and behaviour cloning's), before anything in it is written (the CLI calls it ahead of
    writing the run's recipe)."""
    for kind in FORMATS:
        checkpoints = RunCheckpoint(run_dir, kind)
        progress = checkpoints.progress()
        if progress is not None:
            check_same_seed(progress.get("seed"), seed, checkpoints.latest())


def resume_message(
    found: Path,
    env_steps: int,
    state: dict,
    collector: CollectorConfig,
    logger_backend,
    threads: int | None = None,
) -> str:
    """One line: where the run resumes, and whether it goes on to the bit (``logger_backend``:
    the recipe's, or ``None`` for a logger handed in; ``threads``: the learner's torch threads
    now, against the checkpoint's)."""
    why = [state["inexact"]] if state.get("inexact") else []
    why += limits(collector, logger_backend)
    saved = state.get("threads")
    if threads is not None and saved is not None and saved != threads:
        why.append(
            f"the learner runs on {threads} torch thread(s) where the checkpoint's ran on "
            f"{saved} (the thread count changes the update's float sums; "
            f"collector.learner_threads={saved} keeps it)"
        )
    if not state.get("collector_saved") and not why:
        why.append("the checkpoint holds no collector state")
    head = f"goalmap: resuming from {str(found)!r} at {env_steps} env steps"
    if why:
        return f"{head}; not to the bit: {'; '.join(dict.fromkeys(why))}"
    return f"{head}, to the bit (every part of its state as saved)"


def log_cycle(logger, batch: TensorDictBase, out: dict, env_steps: int) -> None:
    """An update cycle's last losses and the success of the episodes it collected."""
    logger.log_scalar("loss/actor", out["loss_actor"].item(), step=env_steps)
    logger.log_scalar("loss/critic", out["loss_value"].item(), step=env_steps)
    if "loss_alpha" in out:  # the SAC family's temperature
        logger.log_scalar("loss/alpha", out["loss_alpha"].item(), step=env_steps)
    done = batch["next", keys.DONE].squeeze(-1)
    logger.log_scalar(
        "train/episode_success",
        batch["next", keys.SUCCESS][done].float().mean().item(),
        step=env_steps,
    )


def finish(
    run_dir,
    method,
    result: PolicyResult,
    updater: Updater,
    eval_env,
    acting,
    action_frame: str,
    goal_pairs_episodes: int,
) -> None:
    """The run's ``policy.pt`` and, for stage 2, the (asked g, reached g′) pairs the distance
    head learns from: where the policy really gets (``goal_pairs_episodes`` episodes)."""
    run_dir, agent = Path(run_dir), result.agent
    agent.critic.load_state_dict(updater.critic_state())  # an ensemble's first critic
    bad = non_finite_parameters(updater)
    if bad:
        raise RunFailed(
            f"a non-finite parameter ({bad})",
            f"at the end of training ({result.env_steps} env steps)",
            None,
            note="no policy.pt written",
        )
    save_policy(
        agent,
        run_dir / POLICY_FILE,
        task=method.task.id,
        num_cells=agent.actor.num_cells,
        env_steps=result.env_steps,
        success_rate=result.evals[-1]["success_rate"],
        action_frame=action_frame,
        inputs=method.inputs,
    )
    if goal_pairs_episodes and method.writes_goal_pairs:
        pairs = goal_pairs(run_episodes(eval_env, acting, goal_pairs_episodes))
        if not all(bool(torch.isfinite(v).all()) for v in pairs.values()):
            raise RunFailed(
                "non-finite goals in the policy's goal pairs",
                f"at the end of training ({result.env_steps} env steps)",
                None,
                note="goal_pairs.pt not written",
            )
        save_goal_pairs(pairs, run_dir / GOAL_PAIRS_FILE)
