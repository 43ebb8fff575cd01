"""Recipes: YAML files mapped onto typed dataclasses, one section per factory.

A recipe may name a ``base`` recipe (a path relative to itself) whose values it overrides. On the
command line, ``section.field=value`` overrides any field (the value is read as YAML). An unknown
key or a value of the wrong type is a :class:`ConfigError` that names the key and the valid ones.
Each field's documentation is declared with it and printed by ``goalmap keys``.
"""
from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from torchrl_goalmap.errors import ConfigError


def doc(default, text: str):
    """A dataclass field with a default and its documentation."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata={"doc": text})
    return field(default=default, metadata={"doc": text})


@dataclass
class EnvConfig:
    task: str = doc("FetchReach-v4", "Fetch task: FetchReach-v4, FetchPush-v4, FetchPickAndPlace-v4 or FetchSlide-v4.")
    action_frame: str = doc("identity", "Action space the policy acts in: identity, mirror_y, rotate_z_90, rotate_z_45, permute_xyz, half_gain (retrain only the policy).")


@dataclass
class PolicyConfig:
    source: str = doc("train", "train: train the policy here; zoo: use the zoo's trained policy and its goal-reaching pairs for this task (no policy training).")
    init_from: str = doc("", "Start from a trained policy: 'zoo' (the zoo's policy for env.task) or a policy.pt path; '' trains from scratch. With total_frames=0 no training happens.")
    num_cells: list = doc([256, 256, 256], "Hidden widths of actor and critic MLPs (HER paper: 3 x 256).")
    lr_actor: float = doc(1e-3, "Adam learning rate of the actor.")
    lr_critic: float = doc(1e-3, "Adam learning rate of the critic.")
    gamma: float = doc(0.98, "Discount; the TD target is clipped to [-1/(1-gamma), 0].")
    tau: float = doc(0.05, "Soft target update rate per update cycle (HER paper: polyak 0.95).")
    action_l2: float = doc(1.0, "Coefficient of the L2 penalty on actions in the actor loss.")
    noise_std: float = doc(0.2, "Std of Gaussian exploration noise, as a fraction of the action bound.")
    random_eps: float = doc(0.3, "Probability of a uniformly random exploration action.")
    batch_size: int = doc(256, "Replay batch size of one update.")
    workers: int = doc(1, "Collector processes, one env each (MultiSyncCollector when > 1).")
    envs_per_worker: int = doc(1, "Envs each collector process steps together (gymnasium SyncVectorEnv): TorchRL's per-step cost and the policy forward are paid once for all of them.")
    share_model: bool = doc(True, "With envs_per_worker > 1: a worker's envs step one MuJoCo model, each with its own state (envs.share_mujoco_model: the same trajectories, faster collection; benchmarks/throughput.py). false: a model per env, for code that changes the model per env (domain randomisation).")
    frames_per_batch: int = doc(100, "Env steps collected per update cycle, over all workers and envs (a multiple of 50 x workers x envs_per_worker); async: of one worker (a multiple of 50 x envs_per_worker).")
    collector: str = doc("sync", "With workers > 1 — sync: MultiSyncCollector, the workers wait while the learner updates; async: MultiAsyncCollector, they keep collecting (each batch from one worker, policy weights up to a batch old).")
    learner_threads: int = doc(0, "Torch threads of the learner process; 0: every core for sync (the workers wait during updates), the cores left after the workers for async.")
    updates_per_batch: int = doc(40, "Gradient updates per update cycle.")
    update_precision: str = doc("float32", "float32, or bfloat16: the update's hidden layers under torch.autocast(bfloat16); weights, optimiser, output layers and losses stay float32 (precision.py). Pays on CPUs with amx_bf16/avx512_bf16 (benchmarks/update_precision.py); emulated and slower elsewhere. auto: bfloat16 where the CPU has amx_bf16, else float32.")
    total_frames: int = doc(5000, "Env steps of policy training.")
    buffer_size: int = doc(200_000, "Replay capacity in transitions (a multiple of the episode length).")
    her_ratio: float = doc(0.8, "Fraction of replayed transitions relabelled with a future achieved goal; 0 disables HER.")
    reward_threshold: float = doc(0.05, "Success radius (m) of the training reward -[d > radius]; the env's own is 0.05. Smaller trains a more precise policy.")
    her_strategy: str = doc("future", "HER goal selection: future, final, episode or random.")
    grasped_start: float = doc(0.0, "FetchPickAndPlace only: fraction of training episodes that start with the object held in the closed gripper (the HER paper's pick-and-place curriculum: 0.5); evaluation always starts as the task does. 0: off.")
    eval_every_frames: int = doc(1000, "Deterministic evaluation every this many env steps (0: only at the end).")
    eval_episodes: int = doc(20, "Episodes of each deterministic evaluation during training.")
    checkpoint_every_frames: int = doc(50_000, "Save the whole training state (buffer included) every this many env steps, for resuming; 0: never.")
    goal_pairs_episodes: int = doc(200, "Deterministic episodes at the end of training whose (asked goal, reached goal) pairs feed the distance head.")


@dataclass
class InstructionsConfig:
    demonstrations: str = doc("fetch_reach_places.jsonl", "Demonstrations file (JSON lines of instruction, goal); a bare name looks in the bundled data/ folder.")
    encoder: str = doc("auto", "auto: numbers are numeric codes, strings symbolic names; language: strings are English sentences (extra 'language'); or symbolic / numeric.")
    familiarity_threshold: float = doc(0.5, "language: least cosine similarity of a sentence to a taught one (prior set or demonstrations) for it to be read at all.")
    prior: str = doc("", "language: spatial-language prior file; empty: the bundled zoo/spatial_language_prior.pt.")


@dataclass
class DistanceConfig:
    num_cells: list = doc([64, 64], "Hidden widths of the distance head's two fully connected layers.")
    output: str = doc("separable", "separable: Dist = ||r(g) - s(c)||, reached-goal and demonstrated-goal MLPs; norm: norm of one MLP's vector over (c, g); softplus: one MLP's non-negative scalar.")
    lr: float = doc(1e-3, "Adam learning rate.")
    steps: int = doc(3000, "Gradient steps.")
    batch_size: int = doc(512, "Batch of 4-tuples per step.")


@dataclass
class PlannerConfig:
    population: int = doc(256, "CEM candidates per iteration and instruction.")
    elites: int = doc(32, "Lowest-distance candidates refitted each iteration.")
    iterations: int = doc(10, "Maximum CEM iterations.")
    first_population: int = doc(0, "Size of a first, uniform generation shared by every instruction planned at once (separable head: r(g) computed once for all); 0: per instruction, of size population.")
    time_budget_s: float = doc(0.05, "Planning time budget T_S in seconds (checked after each iteration).")
    tolerance: float = doc(1e-3, "Stop once every coordinate's elite std is below this (metres).")
    refusal: bool = doc(True, "Refuse instructions whose planned distance exceeds the threshold: understood=False, the arm holds.")
    refusal_threshold: float = doc(0.0, "Planned-distance threshold (m); 0: calibrate from the demonstrations.")
    refusal_margin: float = doc(2.0, "Calibrated threshold = margin x the largest planned distance over the demonstrations ...")
    refusal_floor: float = doc(0.15, "... and at least this (m): a goal the arm is predicted to miss by half the workspace is not understood.")


@dataclass
class EvaluationConfig:
    episodes: int = doc(100, "Episodes of the instruction pipeline and of the oracle.")


@dataclass
class LoggerConfig:
    backend: str = doc("csv", "Metrics logger: csv (TorchRL CSVLogger), wandb (offline) or none.")
    project: str = doc("torchrl_goalmap", "wandb project name.")


@dataclass
class Recipe:
    seed: int = doc(0, "Seed of torch, numpy and the envs.")
    env: EnvConfig = field(default_factory=EnvConfig, metadata={"doc": "Environment."})
    policy: PolicyConfig = field(default_factory=PolicyConfig, metadata={"doc": "Stage 2: DDPG + HER."})
    instructions: InstructionsConfig = field(default_factory=InstructionsConfig, metadata={"doc": "Instruction set."})
    distance: DistanceConfig = field(default_factory=DistanceConfig, metadata={"doc": "Stage 1: the distance head."})
    planner: PlannerConfig = field(default_factory=PlannerConfig, metadata={"doc": "Stage 1: the CEM goal planner."})
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig, metadata={"doc": "Evaluation."})
    logger: LoggerConfig = field(default_factory=LoggerConfig, metadata={"doc": "Metrics logging."})


def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _check_value(value, expected, key: str):
    if expected is float and isinstance(value, str):
        try:  # YAML 1.1 reads "3e-4" (no dot) as a string
            return float(value)
        except ValueError:
            pass
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if expected is list:
        if isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return value
        raise ConfigError(f"recipe key {key!r}: expected a list of integers, got {value!r}")
    if isinstance(value, expected) and not (expected is int and isinstance(value, bool)):
        return value
    raise ConfigError(f"recipe key {key!r}: expected {expected.__name__}, got {value!r} ({type(value).__name__})")


def _build(cls, data: dict, prefix: str = ""):
    if not isinstance(data, dict):
        raise ConfigError(f"recipe section {prefix.rstrip('.') or '<top>'!r} must be a mapping, got {data!r}")
    fields = _fields(cls)
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        key = prefix + str(name)
        if name not in fields:
            valid = [prefix + n for n in fields]
            close = difflib.get_close_matches(key, valid, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ConfigError(f"unknown recipe key {key!r}; {hint}valid keys: {', '.join(valid)}")
        expected = hints[name]
        if dataclasses.is_dataclass(expected):
            kwargs[name] = _build(expected, value, key + ".")
        else:
            kwargs[name] = _check_value(value, expected, key)
    return cls(**kwargs)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_yaml(path: Path, seen=()) -> dict:
    if not path.exists():
        raise ConfigError(f"recipe {str(path)!r} not found")
    if path.resolve() in seen:
        raise ConfigError(f"recipe {str(path)!r} names itself as a base (cycle)")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"recipe {str(path)!r} is not valid YAML: {str(err).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"recipe {str(path)!r} must be a mapping of sections")
    base = data.pop("base", None)
    if base is not None:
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
    return _build(Recipe, data)


def recipe_to_dict(recipe: Recipe) -> dict:
    return dataclasses.asdict(recipe)


def describe_keys(cls=Recipe, prefix: str = "") -> list[str]:
    """One line per recipe key with its default and documentation."""
    lines = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            lines += describe_keys(hints[f.name], prefix + f.name + ".")
        else:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            lines.append(f"{prefix}{f.name} = {default!r}: {f.metadata.get('doc', '')}")
    return lines
