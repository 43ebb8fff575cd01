"""The factory floor: one ``make_*`` per recipe section, each taking its own section and the
objects already built, and returning a ready part. The training loops compose them; a user
swaps a part by handing in an object where a factory would build one.

Two compositions share every factory: :class:`GoalMethod` (stage 2: networks on (observation,
goal), hindsight relabelling) and :class:`InstructionMethod` (the end-to-end RL baseline: the
same networks on (observation, instruction embedding), a plain buffer, no goal anywhere a
network reads). They differ in what they are, not in flags through the loop.
"""

from __future__ import annotations

import copy
import sys
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential

from torchrl_goalmap import keys
from torchrl_goalmap.assets import zoo_path
from torchrl_goalmap.config import (
    BufferConfig,
    CollectorConfig,
    EnvConfig,
    ExplorationConfig,
    LoggerConfig,
    LossConfig,
    OptimConfig,
    PolicyConfig,
)
from torchrl_goalmap.data.her import (
    EnvGoalReward,
    SparseGoalReward,
    make_her_buffer,
    make_plain_buffer,
    stored_keys,
)
from torchrl_goalmap.envs import EnvFactory, GoalTask
from torchrl_goalmap.errors import CheckpointError, ConfigError
from torchrl_goalmap.modules.agent import (
    GoalAgent,
    load_agent_state,
    load_policy,
    make_agent,
    make_instruction_agent,
)
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.modules.normalizer import NormalizerSnapshot
from torchrl_goalmap.modules.precision import hidden_dtype
from torchrl_goalmap.objectives.off_policy import (
    DETERMINISTIC,
    NetworkShape,
    make_goal_loss,
    network_shape,
)
from torchrl_goalmap.record import make_logger as make_backend_logger
from torchrl_goalmap.seeding import Seeds


def check_collection(cfg: CollectorConfig, task: GoalTask) -> None:
    """A batch is whole episodes of every env, so that each stored episode stays whole for HER."""
    envs = (cfg.workers if cfg.kind == "sync" else 1) * cfg.envs_per_worker
    steps = task.episode_steps
    if task.terminates_at_goal and (cfg.workers > 1 or cfg.envs_per_worker > 1):
        raise ConfigError(
            f"recipe keys 'collector.workers', 'collector.envs_per_worker': {cfg.workers} and "
            f"{cfg.envs_per_worker} with {task.id!r}, whose episodes end at their goal: batches "
            f"of several envs split such episodes for HER; valid: 1 and 1"
        )
    if task.terminates_at_goal:
        return  # one env: its batches follow each other, so episodes stay contiguous
    if cfg.frames_per_batch % (steps * envs):
        raise ConfigError(
            f"recipe key 'collector.frames_per_batch': {cfg.frames_per_batch} must be a multiple "
            f"of {steps} x {envs} ({task.id!r} episodes last {steps} steps; collector.workers="
            f"{cfg.workers}, collector.envs_per_worker={cfg.envs_per_worker}, collector.kind="
            f"{cfg.kind}), so that every stored episode stays whole for HER"
        )


def say_last_batch(cfg: CollectorConfig) -> None:
    """Where ``total_frames`` is not a whole number of batches, says where training ends:
    TorchRL's collectors finish the last batch."""
    if cfg.total_frames % cfg.frames_per_batch:
        whole = -(-cfg.total_frames // cfg.frames_per_batch) * cfg.frames_per_batch
        print(
            f"goalmap: collector.total_frames={cfg.total_frames} is not a whole number of "
            f"batches of {cfg.frames_per_batch} env steps; training runs to {whole}",
            file=sys.stderr,
        )


def make_training_envs(envs: EnvFactory, seeds: Seeds):
    """The training env (the collector's, where it collects in this process) and the
    deterministic evaluation env, seeded apart."""
    return envs(seeds.base), envs.evaluation(seeds.eval_env)


@dataclass
class Exploration:
    """The policies a training run acts with: ``exploration`` (actor + noise, normalising with
    a snapshot a collector can ship), ``collect`` (the collectors' copy: off a CPU learner, a
    CPU copy refreshed each update cycle) and ``acting`` (deterministic, for evaluations)."""

    snapshot: NormalizerSnapshot
    exploration: TensorDictSequential
    collect: TensorDictSequential
    acting: torch.nn.Module
    # the exploration schedule: (decay_frames, final_scale) and the noise it scales
    schedule: tuple[int, float] = (0, 1.0)
    noise: GaussianEpsilonNoise | None = None

    def sync(self, agent: GoalAgent, env_steps: int = 0) -> None:
        """After an update cycle (``env_steps`` collected): the snapshot's statistics, the
        noise's scale on its schedule, the CPU copy's weights."""
        self.snapshot.sync_from(agent.normalizer)
        frames, final = self.schedule
        if frames and self.noise is not None:
            self.noise.set_scale(1.0 - (1.0 - final) * min(1.0, env_steps / frames))
        if self.collect is not self.exploration:
            TensorDict.from_module(self.collect).data.update_(
                TensorDict.from_module(self.exploration).data
            )


def make_exploration(
    agent: GoalAgent, env, cfg: ExplorationConfig, device: torch.device, encoder=()
) -> Exploration:
    """Gaussian-plus-ε exploration around the agent's deterministic actor; a stochastic actor
    explores by sampling itself (``encoder`` modules ahead of either)."""
    snapshot = NormalizerSnapshot(agent.normalizer)
    noise = (
        []
        if agent.shape.stochastic
        else [
            GaussianEpsilonNoise(
                env.action_spec,
                cfg.noise_std,
                cfg.random_eps,
                scheduled=cfg.decay_frames > 0,
            )
        ]
    )
    exploration = TensorDictSequential(*encoder, agent.actor.collection_copy(snapshot), *noise).to(
        device
    )
    schedule = (cfg.decay_frames, cfg.final_scale)
    collect = exploration if device.type == "cpu" else copy.deepcopy(exploration).to("cpu")
    if collect is exploration:
        acting = TensorDictSequential(*encoder, agent.actor) if encoder else agent.actor
    else:
        acting = collect  # its noise is off in deterministic episodes
    return Exploration(
        snapshot, exploration, collect, acting, schedule, exploration[-1] if noise else None
    )


def reward_range(buffer_cfg: BufferConfig, task: GoalTask) -> tuple[float, float]:
    """The rewards the buffer's reward function gives: the env's own, or ``−[d > r]``'s."""
    return task.reward_range if buffer_cfg.reward == "env" else (-1.0, 0.0)


def agent_shape(cfg: LossConfig, policy_cfg: PolicyConfig) -> NetworkShape:
    """The networks the recipe's ``loss.kind`` trains."""
    return network_shape(cfg.kind, quantiles=cfg.quantiles, critic_norm=policy_cfg.critic_norm)


def make_loss(
    agent: GoalAgent,
    cfg: LossConfig,
    optim_cfg: OptimConfig,
    rewards: tuple[float, float],
):
    """TorchRL's ``loss.kind`` loss on the agent (:mod:`torchrl_goalmap.objectives.off_policy`):
    DDPG with the HER paper's target clip (to the returns ``rewards`` allow) and action penalty
    by default."""
    return make_goal_loss(
        cfg.kind,
        agent.actor,
        agent.critic,
        gamma=cfg.gamma,
        action_l2=cfg.action_l2,
        reward_range=rewards,
        hidden_dtype=hidden_dtype(optim_cfg.precision),
    )


def buffer_capacity(cfg: BufferConfig, task: GoalTask) -> int:
    """``buffer.size`` rounded down to whole episodes (at least one)."""
    steps = task.episode_steps
    return max(steps, cfg.size // steps * steps)


def goal_reward(cfg: BufferConfig, task: GoalTask, goal_key=keys.GOAL):
    """The training reward of a transition against ``goal_key``: the env's own
    ``compute_reward`` (``buffer.reward=env``) or ``−[d > buffer.reward_threshold]``."""
    if cfg.reward == "threshold":
        check_reward_threshold(cfg, task)
        return SparseGoalReward(cfg.reward_threshold, goal_key=goal_key)
    if not task.has_compute_reward:
        raise ConfigError(
            f"recipe key 'buffer.reward': env {task.id!r} has no compute_reward; valid: "
            f"threshold (with buffer.reward_threshold)"
        )
    task.check_compute_reward()  # before any training: HER rewards whole batches at once
    return EnvGoalReward(task.compute_reward, goal_key=goal_key)


def check_reward_threshold(cfg: BufferConfig, task: GoalTask) -> None:
    """A threshold reward needs a radius: the recipe's, or the task's own (derived)."""
    if cfg.reward == "threshold" and cfg.reward_threshold <= 0:
        raise ConfigError(
            f"recipe key 'buffer.reward_threshold': 0 takes the task's success radius, and "
            f"{task.id!r} does not say one; set buffer.reward_threshold (or env.success_radius) "
            f"to a positive distance, or buffer.reward=env"
        )


def make_buffer(
    cfg: BufferConfig, task: GoalTask, device: torch.device, returns: LossConfig | None = None
):
    """The HER buffer of stage 2: relabelled with future achieved goals, rewarded as
    :func:`goal_reward` says, terminal at the goal where the task's episodes end there;
    ``returns``: the loss section whose ``n_step`` and ``gamma`` its transitions follow."""
    n_step, gamma = (returns.n_step, returns.gamma) if returns is not None else (1, None)
    env_reward = cfg.reward == "env"
    check_reward_threshold(cfg, task)
    return make_her_buffer(
        buffer_capacity(cfg, task),
        cfg.batch_size,
        her_ratio=cfg.her_ratio,
        strategy=cfg.her_strategy,
        motion_share=cfg.motion_share,
        reward_threshold=None if env_reward else cfg.reward_threshold,
        reward_fn=goal_reward(cfg, task) if env_reward else None,
        # "at the goal" in the buffer's own rewards: the env's, or the threshold form's 0
        terminal_reward=(task.reward_at_goal if env_reward else 0.0)
        if task.terminates_at_goal
        else None,
        n_step=n_step,
        gamma=gamma,
        device=device,
    )


def make_logger(cfg: LoggerConfig, run_dir, name: str = "policy"):
    """The recipe's TorchRL logger under ``run_dir`` (``None`` without a run directory)."""
    return make_backend_logger(cfg.backend, run_dir, name, cfg.project) if run_dir else None


class GoalMethod:
    """Stage 2: actor π(o, g) and critic Q(o, g, a), trained on hindsight-relabelled goals."""

    inputs = "goal"
    writes_goal_pairs = True

    def __init__(self, task: GoalTask):
        self.task = task
        self.instructions = None
        self.encoder: list = []
        self._keep = None

    def env_factory(self, env_cfg: EnvConfig, policy_cfg: PolicyConfig, share_model: bool):
        """Every env of the run (:class:`~torchrl_goalmap.envs.EnvFactory`): the task in the
        recipe's action frame, the training curriculum, the method's instructions (if any)."""
        return EnvFactory(
            self.task,
            action_frame=env_cfg.action_frame,
            grasped_start=policy_cfg.grasped_start,
            instructions=self.instructions,
            share_model=share_model,
        )

    def make_agent(
        self, env, cfg: PolicyConfig, actor=None, critic=None, shape=DETERMINISTIC
    ) -> GoalAgent:
        actor = actor if actor is not None else cfg.actor or None
        critic = critic if critic is not None else cfg.critic or None
        # built even when replaced by a trained one: its initialisation draws from torch's
        # generator, and what follows (exploration noise, replay sampling) must draw the same
        agent = make_agent(env, cfg.num_cells, actor=actor, critic=critic, shape=shape)
        if not cfg.init_from:
            return agent
        path = zoo_path(self.task.id) if cfg.init_from == "zoo" else cfg.init_from
        return load_policy(path, env, self.task.id, actor=actor, critic=critic, shape=shape)[0]

    def make_buffer(self, cfg: BufferConfig, device, returns: LossConfig | None = None):
        return make_buffer(cfg, self.task, device, returns)

    def store(self, batch: TensorDictBase, agent: GoalAgent, buffer, loss_keys) -> None:
        """A collected batch into the normaliser's statistics and the buffer."""
        agent.normalizer.update(
            batch[keys.OBSERVATION], batch[keys.GOAL], batch[keys.NEXT_ACHIEVED_GOAL]
        )
        self._keep = self._keep or stored_keys(batch, loss_keys, buffer)
        buffer.extend(batch.select(*self._keep))


class InstructionMethod(GoalMethod):
    """The end-to-end RL baseline: the same networks on (observation, instruction embedding).

    The envs run in instruction mode (each episode's goal the demonstrated g* of a drawn
    instruction, hidden from the networks), the encoder (fixed) runs ahead of the actor, and the
    buffer is a plain one: nothing to relabel without a goal input. The reward is the training
    reward against g*, computed before g* is dropped from the batch.
    """

    inputs = "instruction"
    writes_goal_pairs = False

    def __init__(self, task: GoalTask, instructions, buffer_cfg: BufferConfig):
        super().__init__(task)
        self.instructions = instructions
        self.encoder = [instructions.make_encoder()]
        self.reward_fn = goal_reward(buffer_cfg, task, goal_key=keys.TARGET_GOAL)

    def make_agent(
        self, env, cfg: PolicyConfig, actor=None, critic=None, shape=DETERMINISTIC
    ) -> GoalAgent:
        if actor is not None or critic is not None or cfg.actor or cfg.critic:
            raise ConfigError(
                "recipe keys 'policy.actor', 'policy.critic': the RL baseline keeps the "
                "library's networks (its comparison with ours is of the same networks); unset them"
            )
        agent = make_instruction_agent(
            env, self.instructions.embedding_dim, cfg.num_cells, shape=shape
        )
        if cfg.init_from:
            load_instruction_agent(agent, cfg.init_from, self.task.id)
        return agent

    def make_buffer(self, cfg: BufferConfig, device, returns: LossConfig | None = None):
        if returns is None or returns.n_step == 1:
            return make_plain_buffer(buffer_capacity(cfg, self.task), cfg.batch_size, device=device)
        # n-step transitions as stage 2 takes them, from the rewards stored against g*
        return make_her_buffer(
            buffer_capacity(cfg, self.task),
            cfg.batch_size,
            her_ratio=0.0,
            n_step=returns.n_step,
            gamma=returns.gamma,
            device=device,
        )

    def store(self, batch: TensorDictBase, agent: GoalAgent, buffer, loss_keys) -> None:
        batch["next", keys.REWARD] = self.reward_fn(batch)
        # An episode keeps its instruction: the next state's embedding is this one's (the
        # encoder ran on the state the actor acted in, not on the next one).
        batch["next", keys.INSTRUCTION_EMBEDDING] = batch[keys.INSTRUCTION_EMBEDDING]
        agent.normalizer.update(batch[keys.OBSERVATION], batch[keys.INSTRUCTION_EMBEDDING])
        self._keep = self._keep or instruction_keys(batch, loss_keys)
        buffer.extend(batch.select(*self._keep))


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
    from torchrl_goalmap import checkpoint

    state = checkpoint.load(path, checkpoint.POLICY_FORMAT)
    if state["task"] != task or state.get("info", {}).get("inputs") != "instruction":
        raise CheckpointError(f"policy {str(path)!r} is not an instruction baseline for {task!r}")
    load_agent_state(agent, state, path)
