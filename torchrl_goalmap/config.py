"""Recipes: YAML files mapped onto typed dataclasses, one section per factory.

A recipe may name a ``base`` recipe (a path relative to itself) whose values it overrides. On the
command line, ``section.field=value`` overrides any field (the value is read as YAML). Everything
is checked when the recipe is read, whether or not the command uses that section: an unknown key,
a value of the wrong type, a choice that is not offered, a number out of its range, NaN or inf is
a :class:`ConfigError` that names the key and what is valid. Each field's documentation is
declared with it and printed by ``goalmap keys``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml

from torchrl_goalmap.device import resolve_device
from torchrl_goalmap.errors import ConfigError
from torchrl_goalmap.imports import is_import_path
from torchrl_goalmap.tasks import EPISODE_STEPS, TASKS

MAX_RECIPE_BYTES = 1 << 20  # a recipe is a page of YAML; anything larger is not one


def doc(default, text: str, **bounds):
    """A dataclass field with a default, its documentation and optional bounds (``ge``, ``gt``,
    ``le``, ``lt``; for lists of integers, each element's)."""
    meta = {"doc": text, **bounds}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


# the action frames the library ships (envs/action_spaces.py); a user's is named by import path
ACTION_FRAMES = (
    "identity",
    "mirror_y",
    "rotate_z_90",
    "rotate_z_45",
    "permute_xyz",
    "half_gain",
    "xyz_only",
    "planar",
)


@dataclass
class EnvConfig:
    task: str = doc(
        "FetchReach-v4",
        "Any registered gymnasium id whose observations are a goal dict (observation, achieved_goal, desired_goal): the Fetch v4 tasks, PointMaze_*-v3, or your own (registered by a module in env.gym_packages).",
    )
    gym_packages: list[str] = doc(
        [],
        "Modules imported before the env is made, for the ids they register (gymnasium_robotics is always imported).",
    )
    kwargs: dict = doc(
        {}, "Keyword arguments passed to gymnasium.make (e.g. continuing_task: false)."
    )
    goal_low: list[float] = doc(
        [],
        "Lower corner of the goal box the planner searches and demonstrations must lie in; []: the env's desired_goal space where finite, else the Fetch task's own box.",
    )
    goal_high: list[float] = doc([], "Upper corner of the goal box; [] as for env.goal_low.")
    max_episode_steps: int = doc(
        0, "Episode length in env steps; 0: the env's registered max_episode_steps.", ge=0
    )
    success_key: str = doc(
        "",
        "The env's info key of its success flag; '': is_success where the env writes it (Fetch), else success (the mazes).",
    )
    success_radius: float = doc(
        0.0,
        "Goal distance within which the task counts a goal reached (follow's success for an instruction without a demonstrated goal, adapt's leave-one-out); 0: the env's distance_threshold (Fetch: 0.05), else the radius at which its compute_reward steps (the mazes: 0.45). Set it where the reward is dense.",
        ge=0.0,
    )
    action_frame: str = doc(
        "identity",
        f"Action space the policy acts in: a shipped frame ({', '.join(ACTION_FRAMES)}: a linear frame of the env's, or fewer action dimensions — xyz_only: no gripper command; planar: dx, dy — with an actor of another output size) or, as env.action_transform, your own. Retrain only the policy.",
    )
    action_transform: str = doc(
        "",
        "Your own action space: a shipped frame name or 'module:callable', called with no arguments and returning a TorchRL Transform that maps the policy's action to the env's (inverse-action, with transform_action_spec where the size changes); '': env.action_frame. Policy files record it, as they record env.action_frame.",
    )
    hold_action: list[float] = doc(
        [],
        "The policy's action that holds the robot still (the refusal hold writes it); []: the action the policy's action space maps closest to the env's zero action.",
    )


@dataclass
class PolicyConfig:
    source: Literal["train", "zoo"] = doc(
        "train",
        "train: train the policy here; zoo: use the zoo's trained policy and its goal-reaching pairs for this task (no policy training).",
    )
    init_from: str = doc(
        "",
        "Start from a trained policy: 'zoo' (the zoo's policy for env.task) or a policy.pt path; '' trains from scratch. With collector.total_frames=0 no training happens.",
    )
    num_cells: list = doc(
        [256, 256, 256], "Hidden widths of actor and critic MLPs (HER paper: 3 x 256).", gt=0
    )
    actor: str = doc(
        "",
        "Your own actor network, 'module:callable' called as factory(obs_dim, goal_dim, action_dim) and returning an nn.Module from the normalised, concatenated (observation, goal) to actions in [-1, 1] (for a stochastic loss.kind: 2 x action_dim outputs, a Gaussian's location and pre-softplus scale); the library keeps the normaliser, keys, action bounds and losses around it. '': an MLP of policy.num_cells.",
    )
    critic: str = doc(
        "",
        "Your own critic network, 'module:callable' called as factory(obs_dim, goal_dim, action_dim) and returning an nn.Module from the normalised, concatenated (observation, goal, action in [-1, 1]) to Q of shape (n, 1) (loss.kind=tqc: (n, loss.quantiles)). '': an MLP of policy.num_cells.",
    )
    critic_norm: Literal["none", "layer", "batch"] = doc(
        "none",
        "Normalisation after each hidden layer of the library's critic MLP: none, layer (LayerNorm), batch (batch renormalisation, CrossQ's).",
    )
    grasped_start: float = doc(
        0.0,
        "FetchPickAndPlace only: fraction of training episodes that start with the object held in the closed gripper (the HER paper's pick-and-place curriculum: 0.5); evaluation always starts as the task does. 0: off.",
        ge=0.0,
        le=1.0,
    )


@dataclass
class ExplorationConfig:
    noise_std: float = doc(
        0.2, "Std of Gaussian exploration noise, as a fraction of the action bound.", ge=0.0
    )
    random_eps: float = doc(
        0.3, "Probability of a uniformly random exploration action.", ge=0.0, le=1.0
    )
    decay_frames: int = doc(
        0,
        "Env steps over which noise_std and random_eps fall linearly to final_scale of their values, then stay; 0: constant (the HER paper's).",
        ge=0,
    )
    final_scale: float = doc(
        0.25,
        "With decay_frames: the fraction of noise_std and random_eps left at its end.",
        ge=0.0,
        le=1.0,
    )


@dataclass
class CollectorConfig:
    kind: Literal["sync", "async"] = doc(
        "sync",
        "With workers > 1 or backend=ray — sync: MultiSyncCollector (ray: every remote collector's share, stacked), the workers wait while the learner updates; async: MultiAsyncCollector (ray: first come, first served), they keep collecting (each batch from one worker, policy weights up to a batch old; not bit-for-bit reproducible).",
    )
    workers: int = doc(
        1, "Collector processes, one env each (a multi-process collector when > 1).", ge=1
    )
    envs_per_worker: int = doc(
        1,
        "Envs each collector process steps together (gymnasium SyncVectorEnv): TorchRL's per-step cost and the policy forward are paid once for all of them.",
        ge=1,
    )
    share_model: bool = doc(
        True,
        "With envs_per_worker > 1: a worker's envs step one MuJoCo model, each with its own state (the same trajectories, faster collection). false: a model per env, for code that changes the model per env (domain randomisation).",
    )
    frames_per_batch: int = doc(
        0,
        "Env steps collected per update cycle, over all workers and envs: a whole number of episodes of each (a multiple of the episode length x workers x envs_per_worker; async: of one worker, episode length x envs_per_worker); any size for a task whose episodes end at the goal (one env). 0: an episode of each env, two with one env (Fetch, one or two envs: 100); goalmap task shows it.",
        ge=0,
    )
    total_frames: int = doc(5000, "Env steps of policy training.", ge=0)
    learner_threads: int = doc(
        0,
        "Torch threads of the learner (updates and evaluations); 0: an equal share of the cores this process may use among the live goalmap runs on the machine, less the cores async workers keep busy, checked every update cycle (OMP_NUM_THREADS in the environment overrides it). Set a number for bit-identical reruns: the thread count changes the update's float sums.",
        ge=0,
    )
    backend: Literal["local", "ray"] = doc(
        "local",
        "local: this machine's processes (TorchRL's Collector / MultiSyncCollector / MultiAsyncCollector); ray: collector.workers remote collectors on a Ray cluster (TorchRL's RayCollector; needs the 'distributed' extra), each stepping envs_per_worker envs, the learner here.",
    )
    ray_address: str = doc(
        "",
        "backend=ray: the cluster to join ('auto': the one `ray start` runs on this node; 'host:port': another); '': start a local cluster for this run.",
    )
    ray_cpus_per_worker: float = doc(
        1.0, "backend=ray: CPUs Ray reserves for each remote collector.", gt=0.0
    )
    ray_memory_mb_per_worker: int = doc(
        1024, "backend=ray: memory (MiB) Ray reserves for each remote collector.", ge=64
    )
    ray_env_vars: str = doc(
        "",
        "backend=ray: comma-separated names of environment variables passed to the remote collectors besides MUJOCO_GL, OMP_NUM_THREADS, MKL_NUM_THREADS, PYTHONPATH and WANDB_MODE.",
    )


@dataclass
class BufferConfig:
    size: int = doc(
        200_000,
        "Replay capacity in transitions (rounded down to a multiple of the episode length).",
        ge=50,
    )
    batch_size: int = doc(256, "Replay batch size of one update.", ge=1)
    her_ratio: float = doc(
        0.8,
        "Fraction of replayed transitions relabelled with a future achieved goal; 0 disables HER.",
        ge=0.0,
        le=1.0,
    )
    her_strategy: Literal["future", "final", "episode", "random"] = doc(
        "future", "HER goal selection."
    )
    motion_share: float = doc(
        0.0,
        "Share of each replayed batch drawn from episodes in proportion to how far their achieved goal travelled (a uniform step within each), the rest uniformly: where the exploring policy seldom moves the goal object, the episodes that did are the ones HER learns from. 0: uniform (the HER paper's).",
        ge=0.0,
        le=1.0,
    )
    reward: Literal["env", "threshold"] = doc(
        "env",
        "The training reward of a relabelled transition — env: the env's own compute_reward (its success radius and reward values); threshold: -[d > buffer.reward_threshold] on every sampled transition, for a radius tighter than the env's (the Fetch recipes train so; at the env's radius the two are equal).",
    )
    reward_threshold: float = doc(
        0.0,
        "reward=threshold: success radius of the training reward -[d > radius]; 0: the task's own (env.success_radius, else the env's: Fetch's 0.05). Smaller trains a more precise policy.",
        ge=0.0,
    )


@dataclass
class OptimConfig:
    lr_actor: float = doc(1e-3, "Adam learning rate of the actor.", gt=0.0)
    lr_critic: float = doc(1e-3, "Adam learning rate of the critic.", gt=0.0)
    updates_per_batch: int = doc(40, "Gradient updates per update cycle.", ge=0)
    precision: Literal["float32", "bfloat16", "auto"] = doc(
        "float32",
        "float32, or bfloat16: the update's hidden layers under torch.autocast(bfloat16); weights, optimiser, output layers and losses stay float32. Pays on CPUs with amx_bf16/avx512_bf16 (benchmarks/update_precision.py); emulated and slower elsewhere. auto: bfloat16 where the CPU has amx_bf16, else float32.",
    )


@dataclass
class LossConfig:
    kind: Literal["ddpg", "td3", "sac", "tqc", "crossq", "redq"] = doc(
        "ddpg",
        "Stage 2's off-policy loss, TorchRL's own: ddpg (the paper's: DDPGLoss with the HER paper's target clip and action penalty), td3 (TD3Loss: twin critics, target smoothing, the actor updated every other step; the same clip), sac (SACLoss), tqc (TQCLoss: 2 critics of loss.quantiles return quantiles), crossq (CrossQLoss: no target networks; pair with policy.critic_norm=batch), redq (REDQLoss: 10 critics). sac, tqc, crossq and redq train a stochastic actor (a tanh-squashed Gaussian, sampled when collecting, its mode when evaluating), so exploration.noise_std and random_eps do not apply to them; a policy.actor factory then returns 2 x action_dim outputs. docs/performance.md says which to pick.",
    )
    gamma: float = doc(
        0.98,
        "Discount; ddpg and td3 clip the TD target to the returns the rewards allow ([-1/(1-gamma), 0] for Fetch).",
        gt=0.0,
        lt=1.0,
    )
    tau: float = doc(
        0.05, "Soft target update rate per update cycle (HER paper: polyak 0.95).", gt=0.0, le=1.0
    )
    action_l2: float = doc(
        1.0, "ddpg: coefficient of the L2 penalty on actions in the actor loss.", ge=0.0
    )
    quantiles: int = doc(25, "tqc: return quantiles of each critic.", ge=2)
    n_step: int = doc(
        1,
        "Steps of reward in each TD target: the replayed transition's reward and up to n_step - 1 more of its episode, each against its (relabelled) goal, then the bootstrap discounted by gamma^steps (TorchRL's steps_to_next_obs, which every loss.kind reads). 1: TD(0), the HER paper's. Larger propagates a reached goal back faster, at a bias towards the exploring policy's returns.",
        ge=1,
    )


@dataclass
class InstructionsConfig:
    demonstrations: str = doc(
        "",
        "Demonstrations file (JSON lines of instruction, goal); a bare name looks in the bundled demonstrations folder. '': the task's bundled places (the Fetch tasks, PointMaze_UMaze), none elsewhere: policy training needs none, the commands that plan say to set it.",
    )
    encoder: str = doc(
        "auto",
        "auto: numbers are numeric codes, strings symbolic names; language: strings are English sentences (extra 'language'); symbolic / numeric; or your own encoder, 'module:callable' mapping a list of instructions (strings, or lists of numbers) to a float tensor (batch, dim): an instruction no demonstration used reaches it as typed.",
    )
    familiarity_threshold: float = doc(
        0.5,
        "language: least cosine similarity of a sentence to a taught one (prior set or demonstrations) for it to be read at all.",
        ge=-1.0,
        le=1.0,
    )
    prior: str = doc("", "language: spatial-language prior file; empty: the bundled one.")
    model: str = doc(
        "",
        "language: the sentence-transformers model sentences are embedded with — a local model directory or the name of a model in the local Hugging Face cache (nothing downloads); '': the bundled all-MiniLM-L6-v2. Another model needs a prior trained with it (goalmap train-language-prior --model, then instructions.prior).",
    )


@dataclass
class DistanceConfig:
    num_cells: list = doc(
        [64, 64], "Hidden widths of the distance head's two fully connected layers.", gt=0
    )
    output: Literal["separable", "norm", "softplus"] = doc(
        "separable",
        "separable: Dist = ||r(g) - s(c)||, reached-goal and demonstrated-goal MLPs; norm: norm of one MLP's vector over (c, g); softplus: one MLP's non-negative scalar.",
    )
    instruction_path: Literal["linear+mlp", "mlp"] = doc(
        "linear+mlp",
        "How the separable head's s(c) reads the instruction: linear+mlp: an affine map plus an MLP residual that starts at zero (an affine instruction-to-goal map is fitted exactly from few demonstrations and extrapolated); mlp: the MLP alone.",
    )
    residual_weight_decay: float = doc(
        0.0,
        "Decoupled weight decay (AdamW) on the separable head's residual corrections (r(g)'s correction of the asked goal, the MLP beside s(c)'s linear path): how strongly they are held to zero where the data do not insist.",
        ge=0.0,
    )
    anchor_weight: float = doc(
        1.0,
        "Separable head: weight of the loss holding r(g) to the reached goal g' and s(c) to the demonstrated goal g* (Eq. 2 alone leaves both free up to a rigid motion); 0: Eq. 2 only.",
        ge=0.0,
    )
    calibration_pairs: float = doc(
        0.2,
        "Separable head: fraction of the policy's (g, g') pairs held out of training to calibrate r(g)'s correction of the asked goal: r(g) = g + a * correction, a the least-squares gain on the held-out pairs in [0, 1] (0 where the policy's offsets are noise no fit predicts); 0: no pairs held out, a = 1.",
        ge=0.0,
        lt=1.0,
    )
    lr: float = doc(1e-3, "Adam learning rate.", gt=0.0)
    steps: int = doc(
        1000,
        "Gradient steps (with batch_size 0 each is the exact gradient; minibatches want about 3000).",
        ge=1,
    )
    batch_size: int = doc(
        0,
        "Batch of 4-tuples per step; 0 (or at least as many as there are): every tuple every step (the exact gradient), where the separable head computes r(g) once per (g, g') pair and s(c) once per demonstration (the tuples are their cross product), so a step costs about as much as a minibatch of 512 and needs no sampling noise averaged away.",
        ge=0,
    )
    fold_steps: int = doc(
        300,
        "Leave-one-out (adapt): gradient steps of each fold's instruction half s(c), over every tuple of its set, the goal half r(g) kept: s(c) starts from its ridge fit and settles within a few hundred exact steps, so the folds cost less than the head's own fit.",
        ge=1,
    )


@dataclass
class PlannerConfig:
    population: int = doc(64, "CEM candidates per iteration and instruction.", ge=1)
    elites: int = doc(
        8, "Lowest-distance candidates refitted each iteration (at most the population).", ge=1
    )
    iterations: int = doc(10, "Maximum CEM iterations.", ge=1)
    first_population: int = doc(
        4096,
        "Size of a first, uniform generation shared by every instruction planned at once (a head with shared_cost_fn, as the library's: r(g) computed once for all, so a wide first look costs one pass for the whole batch); 0, or a head without it: the first generation is per instruction, of size population.",
        ge=0,
    )
    time_budget_s: float = doc(
        0.0,
        "Planning time budget T_S in seconds, checked after each iteration; 0: none (every iteration runs). A budget makes the plan depend on the machine's speed: runs are then not bit-for-bit reproducible.",
        ge=0.0,
    )
    tolerance: float = doc(
        1e-3,
        "An instruction's search stops once every coordinate of its elite std is below this (metres); the planner stops when every instruction's has.",
        ge=0.0,
    )
    refusal: bool = doc(
        True,
        "Refuse instructions whose planned distance exceeds the threshold: understood=False, the arm holds.",
    )
    refusal_threshold: float = doc(
        0.0, "Planned-distance threshold (m); 0: calibrate from the demonstrations.", ge=0.0
    )
    refusal_margin: float = doc(
        2.0,
        "Calibrated threshold = margin x the largest planned distance over the demonstrations ...",
        gt=0.0,
    )
    refusal_floor: float = doc(
        0.0,
        "... and at least this: a goal the arm is predicted to miss by far is not understood. 0: three of the task's success radii (Fetch: 0.15 m), a tenth of the goal box's diagonal where the radius is not known.",
        ge=0.0,
    )


@dataclass
class EvaluationConfig:
    episodes: int = doc(
        100, "Episodes of the instruction pipeline and of the oracle (goalmap evaluate).", ge=1
    )
    every_frames: int = doc(
        -1,
        "During policy training: a deterministic evaluation every this many env steps (0: only at the end; -1: every 20 of the task's episodes, Fetch's 1,000 steps). Checked after each collected batch: it runs at the first batch boundary at or past each multiple and is recorded at the env steps it ran at.",
        ge=-1,
    )
    train_episodes: int = doc(
        20, "Episodes of each deterministic evaluation during policy training.", ge=1
    )
    goal_pairs_episodes: int = doc(
        -1,
        "Deterministic episodes at the end of policy training whose (asked goal, reached goal) pairs feed the distance head (0: none; -1: 10,000 env steps' worth of the task's episodes, at least 20: Fetch's 200).",
        ge=-1,
    )


@dataclass
class CheckpointConfig:
    every_frames: int = doc(
        50_000,
        "Save the whole training state (buffer included) every this many env steps (at the first batch boundary at or past each multiple), for resuming; 0: never. A resume continues to the bit (every random stream, each env's pending reset, the metrics files cut back), except with collector.kind=async, collector.backend=ray, an episode in progress at the checkpoint, or a logger other than csv; the resume message says which.",
        ge=0,
    )


@dataclass
class BaselineConfig:
    kind: Literal["rl", "bc"] = doc(
        "rl",
        "goalmap baseline — rl: DDPG on (observation, instruction embedding), no goal and no HER, trained for collector.total_frames with this recipe's collector, buffer, optim and loss sections; bc: behaviour cloning of an expert's (instruction, observation, action) pairs with TorchRL's BCLoss.",
    )
    bc_pairs: int = doc(
        1024, "bc: state-action pairs the expert records (exactly this many).", ge=1
    )
    bc_expert: str = doc(
        "zoo",
        "bc: the expert acting on the demonstrated goal g*: 'zoo' (the zoo's policy for env.task) or a policy.pt path.",
    )
    bc_steps: int = doc(5000, "bc: gradient steps.", ge=1)
    bc_batch_size: int = doc(256, "bc: batch of pairs per step (at most the dataset).", ge=1)
    bc_lr: float = doc(1e-3, "bc: Adam learning rate.", gt=0.0)
    bc_checkpoint_every: int = doc(
        1000,
        "bc: save the clone's training state (weights, normaliser, optimiser, generators) every this many steps into the run directory, for goalmap baseline --resume, which goes on to the bit; 0: never.",
        ge=0,
    )


@dataclass
class LoggerConfig:
    backend: str = doc(
        "csv",
        "Metrics logger: csv (TorchRL CSVLogger), wandb (offline), tensorboard (TorchRL TensorboardLogger; extra 'tensorboard'), none, or your own: 'module:callable' called as factory(exp_name=..., log_dir=RUN/metrics) and returning a TorchRL Logger (MLFlowLogger, a subclass of your own), which also gets the evaluation videos. Metrics are namespaced alike in each: train/, eval/, loss/.",
    )
    project: str = doc("torchrl_goalmap", "wandb project name.")


@dataclass
class Recipe:
    seed: int = doc(0, "Seed of torch, numpy and the envs.", ge=0, lt=2**31)
    device: Literal["auto", "cpu", "cuda"] = doc(
        "auto",
        "Where the learner runs — networks, loss, optimisers, normaliser, replay sampling, distance head and planner (auto: CUDA when available, else CPU). Envs and collectors stay on CPU with a copy of the policy synced each update cycle.",
    )
    env: EnvConfig = field(default_factory=EnvConfig, metadata={"doc": "Environment."})
    policy: PolicyConfig = field(
        default_factory=PolicyConfig,
        metadata={"doc": "Stage 2: the goal-conditioned actor and critic."},
    )
    exploration: ExplorationConfig = field(
        default_factory=ExplorationConfig, metadata={"doc": "Exploration noise of collection."}
    )
    collector: CollectorConfig = field(
        default_factory=CollectorConfig, metadata={"doc": "Collection of training data."}
    )
    buffer: BufferConfig = field(
        default_factory=BufferConfig, metadata={"doc": "Replay buffer and HER."}
    )
    optim: OptimConfig = field(
        default_factory=OptimConfig, metadata={"doc": "Optimisers and updates."}
    )
    loss: LossConfig = field(
        default_factory=LossConfig, metadata={"doc": "Stage 2's off-policy loss."}
    )
    instructions: InstructionsConfig = field(
        default_factory=InstructionsConfig, metadata={"doc": "Instruction set."}
    )
    distance: DistanceConfig = field(
        default_factory=DistanceConfig, metadata={"doc": "Stage 1: the distance head."}
    )
    planner: PlannerConfig = field(
        default_factory=PlannerConfig, metadata={"doc": "Stage 1: the CEM goal planner."}
    )
    evaluation: EvaluationConfig = field(
        default_factory=EvaluationConfig, metadata={"doc": "Evaluation."}
    )
    checkpoint: CheckpointConfig = field(
        default_factory=CheckpointConfig, metadata={"doc": "Checkpoints for resuming."}
    )
    baseline: BaselineConfig = field(
        default_factory=BaselineConfig,
        metadata={"doc": "The end-to-end baselines (goalmap baseline)."},
    )
    logger: LoggerConfig = field(default_factory=LoggerConfig, metadata={"doc": "Metrics logging."})


def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_bounds(value, meta: dict, key: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"recipe key {key!r}: {value!r} is not a finite number")
    for bound, ok, word in (
        ("ge", lambda v, b: v >= b, ">="),
        ("gt", lambda v, b: v > b, ">"),
        ("le", lambda v, b: v <= b, "<="),
        ("lt", lambda v, b: v < b, "<"),
    ):
        if bound in meta and not ok(value, meta[bound]):
            raise ConfigError(f"recipe key {key!r}: {value!r} must be {word} {meta[bound]!r}")


def _check_value(value, expected, key: str, meta: dict):
    if typing.get_origin(expected) is Literal:
        choices = typing.get_args(expected)
        if value not in choices or isinstance(value, bool):
            close = difflib.get_close_matches(str(value), choices, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"recipe key {key!r}: {value!r} is not a valid choice{hint}; "
                f"valid: {', '.join(choices)}"
            )
        return value
    if expected is float and isinstance(value, str):
        try:  # YAML 1.1 reads "3e-4" (no dot) as a string
            value = float(value)
        except ValueError:
            pass
    if expected is float and _is_int(value):
        value = float(value)
    if typing.get_origin(expected) is list:
        (item,) = typing.get_args(expected)
        if not isinstance(value, list):
            raise ConfigError(
                f"recipe key {key!r}: expected a list of {item.__name__}, got {value!r}"
            )
        return [_check_value(v, item, key, meta) for v in value]
    if expected is dict:
        if not (isinstance(value, dict) and all(isinstance(k, str) for k in value)):
            raise ConfigError(
                f"recipe key {key!r}: expected a mapping of names to values, got {value!r}"
            )
        return value
    if expected is list:
        if not (isinstance(value, list) and value and all(_is_int(v) for v in value)):
            raise ConfigError(
                f"recipe key {key!r}: expected a non-empty list of integers, got {value!r}"
            )
        for v in value:
            _check_bounds(v, meta, key)
        return value
    if isinstance(value, expected) and not (expected is int and isinstance(value, bool)):
        if expected in (int, float):
            _check_bounds(value, meta, key)
        return value
    if value is None:  # `key=` on the command line, `key:` in YAML
        empty = " (for the empty string write key='')" if expected is str else ""
        raise ConfigError(f"recipe key {key!r}: no value; expected {expected.__name__}{empty}")
    raise ConfigError(
        f"recipe key {key!r}: expected {expected.__name__}, got {value!r} ({type(value).__name__})"
    )


def _build(cls, data: dict, prefix: str = ""):
    if not isinstance(data, dict):
        raise ConfigError(
            f"recipe section {prefix.rstrip('.') or '<top>'!r} must be a mapping, got {data!r}"
        )
    fields = _fields(cls)
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        key = prefix + str(name)
        if name not in fields:
            valid = [prefix + n for n in fields]
            close = nearest_key(key, valid)
            hint = f"did you mean {close!r}? " if close else ""
            raise ConfigError(f"unknown recipe key {key!r}; {hint}valid keys: {', '.join(valid)}")
        expected = hints[name]
        if dataclasses.is_dataclass(expected):
            kwargs[name] = _build(expected, value, key + ".")
        else:
            kwargs[name] = _check_value(value, expected, key, fields[name].metadata)
    return cls(**kwargs)


def leaf_keys(cls=None, prefix: str = "") -> list[str]:
    """Every dotted key a recipe has (``seed``, ``env.task`` …)."""
    cls = Recipe if cls is None else cls
    hints, out = typing.get_type_hints(cls), []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out += leaf_keys(hints[f.name], f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def nearest_key(key: str, here: list[str] = ()) -> str | None:
    """The recipe key ``key`` most likely meant: the same name in another section first
    (``optim.gamma`` → ``loss.gamma``), else the closest spelling among the keys ``here`` (its
    own section's), else among every section's."""
    keys_ = leaf_keys()
    name = key.rsplit(".", 1)[-1]
    same_name = [k for k in keys_ if k.rsplit(".", 1)[-1] == name and k != key]
    if same_name:
        return same_name[0]
    for candidates in (list(here), keys_):
        close = difflib.get_close_matches(key, candidates, n=1)
        if close:
            return close[0]
    return None


def check_recipe(recipe: Recipe) -> Recipe:
    """What no single key can say: the checks between keys."""
    p, c = recipe.planner, recipe.collector
    resolve_device(recipe.device)  # 'cuda' where torch sees none is one line, before any run
    if p.elites > p.population:
        raise ConfigError(
            f"recipe key 'planner.elites': {p.elites} must be at most "
            f"planner.population={p.population}"
        )
    if c.ray_env_vars and not all(n.strip().isidentifier() for n in c.ray_env_vars.split(",")):
        raise ConfigError(
            f"recipe key 'collector.ray_env_vars': {c.ray_env_vars!r} must be comma-separated "
            f"environment variable names"
        )
    enc = recipe.instructions.encoder
    if enc not in ("auto", "language", "symbolic", "numeric") and not is_import_path(enc):
        raise ConfigError(
            f"recipe key 'instructions.encoder': {enc!r} is not a valid choice; valid: auto, "
            f"language, symbolic, numeric or 'module:callable'"
        )
    backend = recipe.logger.backend
    if backend not in ("csv", "wandb", "tensorboard", "none") and not is_import_path(backend):
        raise ConfigError(
            f"recipe key 'logger.backend': {backend!r} is not a valid choice; valid: csv, wandb, "
            f"tensorboard, none or 'module:callable'"
        )
    env = recipe.env
    for key in ("action_frame", "action_transform"):
        value = getattr(env, key)
        if value and value not in ACTION_FRAMES and not is_import_path(value):
            close = difflib.get_close_matches(value, ACTION_FRAMES, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"recipe key 'env.{key}': {value!r} is not a shipped frame{hint}; valid: "
                f"{', '.join(ACTION_FRAMES)} or 'module:callable'"
            )
    if env.action_transform:
        if env.action_frame not in ("identity", env.action_transform):
            raise ConfigError(
                f"recipe keys 'env.action_frame', 'env.action_transform': "
                f"{env.action_frame!r} and {env.action_transform!r} name two action spaces; "
                f"set one"
            )
        env.action_frame = env.action_transform  # one name for the policy's action space below
    # the Fetch tasks' episodes last 50 steps: checked here, before any env is made; another
    # task's length is checked against its env when training starts (check_collection)
    steps = recipe.env.max_episode_steps or (EPISODE_STEPS if recipe.env.task in TASKS else 0)
    envs = (c.workers if c.kind == "sync" else 1) * c.envs_per_worker
    if steps and c.frames_per_batch % (steps * envs):
        raise ConfigError(
            f"recipe key 'collector.frames_per_batch': {c.frames_per_batch} must be a multiple of "
            f"{steps} x {envs} ({steps}-step episodes; collector.workers={c.workers}, "
            f"collector.envs_per_worker={c.envs_per_worker}, collector.kind={c.kind}), so that "
            f"every stored episode stays whole for HER"
        )
    if recipe.policy.grasped_start and recipe.env.task != "FetchPickAndPlace-v4":
        raise ConfigError(
            f"recipe key 'policy.grasped_start': {recipe.policy.grasped_start} with "
            f"env.task={recipe.env.task!r}; only FetchPickAndPlace-v4 can start "
            f"grasped (0 turns it off)"
        )
    return recipe


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_yaml(path: Path, seen=()) -> dict:
    if not path.exists():
        raise ConfigError(f"recipe {str(path)!r} not found")
    if not path.is_file():
        raise ConfigError(f"recipe {str(path)!r} is not a file")
    if path.resolve() in seen:
        raise ConfigError(f"recipe {str(path)!r} names itself as a base (cycle)")
    if path.stat().st_size > MAX_RECIPE_BYTES:
        raise ConfigError(
            f"recipe {str(path)!r} is {path.stat().st_size} bytes; a recipe is at "
            f"most {MAX_RECIPE_BYTES} bytes of YAML"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(
            f"recipe {str(path)!r} cannot be read as UTF-8 text ({type(err).__name__})"
        ) from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as err:
        raise ConfigError(
            f"recipe {str(path)!r} is not valid YAML: {str(err).splitlines()[0]}"
        ) from None
    if not isinstance(data, dict):
        raise ConfigError(f"recipe {str(path)!r} must be a mapping of sections")
    base = data.pop("base", None)
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(f"recipe {str(path)!r}: base must be a path, got {base!r}")
        data = _merge(_read_yaml(path.parent / base, (*seen, path.resolve())), data)
    return data


def parse_override(text: str) -> tuple[list[str], object]:
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    return key.strip().split("."), value


def load_recipe(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Recipe:
    """Reads a recipe (and its bases), applies ``key=value`` overrides, validates everything."""
    data = _read_yaml(Path(path)) if path is not None else {}
    for text in overrides:
        parts, value = parse_override(text)
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {text!r}: {p!r} is not a section")
        node[parts[-1]] = value
    return check_recipe(_build(Recipe, data))


def recipe_to_dict(recipe: Recipe) -> dict:
    return dataclasses.asdict(recipe)


def env_section(data: dict) -> EnvConfig:
    """An ``env`` section from a mapping (as a zoo entry stores it), checked as a recipe's is."""
    return _build(EnvConfig, data, "env.")


def describe_keys(cls=Recipe, prefix: str = "") -> list[str]:
    """One line per recipe key with its default and documentation, section by section."""
    lines = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            lines.append(f"[{prefix}{f.name}] {f.metadata.get('doc', '')}")
            lines += describe_keys(hints[f.name], prefix + f.name + ".")
        else:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            choices = (
                typing.get_args(hints[f.name])
                if typing.get_origin(hints[f.name]) is Literal
                else ()
            )
            extra = f" (one of: {', '.join(choices)})" if choices else ""
            lines.append(f"{prefix}{f.name} = {default!r}: {f.metadata.get('doc', '')}{extra}")
    return lines
