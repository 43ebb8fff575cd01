"""What the paper's experiment scripts share: a resumable results file, and the three methods
run the same way — ours (stage 2 training, then the whole instruction pipeline with a head on
the demonstrations), the RL baseline and the BC baseline — each evaluated by one function on
the same instructions, episodes and seeds.

Every figure a method reports is the success of a *whole* pipeline against the demonstrated g*
of each instruction (``evaluate_instruction_policy``): ours plans the goal with its distance
head, the baselines act on the instruction directly.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from _common import RESULTS, speed_at_start
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

from torchrl_goalmap.assets import zoo_entry, zoo_goal_pairs_path
from torchrl_goalmap.collectors.episodes import run_episodes
from torchrl_goalmap.config import Recipe, load_recipe
from torchrl_goalmap.data.goal_pairs import goal_pairs, load_goal_pairs
from torchrl_goalmap.data.instructions import InstructionSet
from torchrl_goalmap.envs import describe_task, goal_box, make_env
from torchrl_goalmap.errors import TrainingStopped
from torchrl_goalmap.modules.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.record import commit, cpu_model, provenance, write_result
from torchrl_goalmap.seeding import Seeds, seed_everything
from torchrl_goalmap.training.distance import build_tuples, train_distance_head
from torchrl_goalmap.training.policy import PolicyResult
from torchrl_goalmap.workflows.common import calibrated_threshold, recipe_planner
from torchrl_goalmap.workflows.train import (
    evaluate_instruction_policy,
    load_instructions,
    record_expert,
    train_bc,
    train_policy,
)
from torchrl_goalmap.workflows.zoo import load_zoo_policy

RECIPES = Path(__file__).parents[1] / "recipes"
TASK_RECIPES = {
    "FetchReach-v4": RECIPES / "fetch_reach.yaml",
    "FetchPush-v4": RECIPES / "fetch_push.yaml",
    "FetchPickAndPlace-v4": RECIPES / "fetch_pick_and_place.yaml",
    "FetchSlide-v4": RECIPES / "fetch_slide.yaml",
}


def script_of(data: dict) -> str | None:
    """The experiment script whose command made a results file (``data_efficiency``), or None
    for a file that does not say."""
    found = re.search(r"benchmarks/(\w+)\.py", str(data.get("command", "")))
    return found.group(1) if found else None


def read_results(path: Path, script: str | None = None) -> dict:
    """A results file's contents. ValueError, one line naming the file and what was expected,
    for a missing or unreadable file, one without runs, or (``script``) another script's."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such results file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a JSON results file ({err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("runs"), dict):
        raise ValueError(f"{path}: a results file holds a 'runs' mapping; this one has none")
    made_by = script_of(data)
    if script is not None and made_by not in (None, script):
        raise ValueError(f"{path}: made by {made_by}.py, not {script}.py")
    return data


def replot(path: Path, script: str, finish: Callable[[Results, Path], int]) -> int:
    """An experiment script's ``--replot``: its ratios and figure recomputed from the runs an
    existing results file of its own holds (exit 2, one line, for any other file)."""
    try:
        if not read_results(path, script)["runs"]:
            raise ValueError(f"{path}: holds no runs yet; run the script without --replot first")
    except ValueError as err:
        print(f"{script}: {err}", file=sys.stderr)
        return 2
    return finish(Results(path, {}, measured=False), path)


class Results:
    """A JSON file of runs keyed by name; a rerun skips every run already in it."""

    def __init__(self, path: Path, meta: dict, measured: bool = True):
        """``measured=False``: this process redraws what the file holds, measuring nothing
        (the machine's speed the file records stays that of the runs' own invocation)."""
        self.path, self.measured = path, measured
        self.data = json.loads(path.read_text()) if path.exists() else {"runs": {}}
        # a new invocation's command: the one it replaces joins the earlier ones, so that every
        # run the file keeps still has the command that made it
        old, new = self.data.get("command"), meta.get("command")
        if old and new and old != new and old not in self.data.get("earlier_commands", []):
            self.data.setdefault("earlier_commands", []).append(old)
        self.data.update(meta)

    def has(self, key: str) -> bool:
        return key in self.data["runs"]

    def put(self, key: str, run: dict) -> None:
        # the code and the processor that made this run (a results file gathers runs made at
        # several commits, perhaps on several machines)
        self.data["runs"][key] = {"cpu": cpu_model(), **run, "commit": commit()}
        self.save()

    def runs(self, **match) -> list[dict]:
        return [
            r for r in self.data["runs"].values() if all(r.get(k) == v for k, v in match.items())
        ]

    def distinct(self, *fields: str) -> list:
        """The distinct values (tuples with several fields) of ``fields`` over the stored runs,
        in the order they were first stored: the tasks a results file holds, not only this
        command's."""
        seen = {tuple(r.get(f) for f in fields): None for r in self.data["runs"].values()}
        return [k if len(fields) > 1 else k[0] for k in seen]

    def save(self) -> None:
        # the raw loop's speed is this process's (a file gathers invocations, perhaps machines:
        # each run keeps its own). A redraw measures nothing: the file keeps the commit and
        # machine of the invocation that last measured
        meta = provenance()
        if self.measured:
            meta["raw_steps_per_s"] = speed_at_start()
        else:
            meta = {k: self.data.get(k, v) for k, v in meta.items()}
        self.data.update(meta)
        write_result(self.path, self.data, meta)

    def made_by(self) -> str:
        """The commits and processors of the stored runs, for a figure's title (a run made
        before runs recorded their processor counts as unrecorded)."""
        runs = self.data["runs"].values()
        commits = sorted({str(r.get("commit") or "unrecorded") for r in runs})
        cpus = sorted({str(r.get("cpu") or "unrecorded") for r in runs})
        return f"runs at {', '.join(commits)} · on {', '.join(cpus)}"


def point_dir(runs_dir: Path | None, key: str) -> Path | None:
    """The run directory of one training point (``task/method/seed`` → ``task_method_seed``):
    its checkpoints, so that a point stopped part-way continues there when the script is rerun."""
    return None if runs_dir is None else Path(runs_dir) / key.replace("/", "_")


def train_point(recipe: Recipe, run_dir: Path | None, **kwargs) -> PolicyResult:
    """``train_policy`` for one experiment point: from ``run_dir``'s last checkpoint when there
    is one (``recipe.checkpoint.every_frames`` says how often it is written), else from 0."""
    if run_dir is not None:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
    try:
        return train_policy(recipe, run_dir, progress=False, resume=run_dir is not None, **kwargs)
    except TrainingStopped as stop:
        stop.run_dir = run_dir  # the stop line names the point that stopped
        raise


def stoppable(main: Callable[[], int]) -> int:
    """Runs an experiment script's ``main``; a SIGINT or SIGTERM stops the point in training at
    the end of an update cycle, writes its checkpoint and exits with 128 + the signal's number:
    rerunning the same command continues it."""
    try:
        return main()
    except TrainingStopped as stop:
        where = "its checkpoint written" if stop.checkpointed else "no run directory to resume"
        run_dir = getattr(stop, "run_dir", None)
        point = f" in {str(run_dir)!r}" if run_dir is not None else ""
        print(
            f"stopped at {stop.env_steps} env steps{point} ({where}); rerun to continue", flush=True
        )
        return 128 + stop.signum


OWN_RECIPES: dict[str, Path] = {}  # task id -> a recipe file given in --tasks


def resolve_tasks(entries: list[str], own: bool = True) -> list[str]:
    """The task ids of ``--tasks`` entries: a shipped task's id (its recipe under ``recipes/``)
    or (``own``) a recipe file of one's own, any goal task (its ``env.task`` is the id the
    results are keyed by). Raises ``ValueError`` with one line for anything else."""
    tasks = []
    for entry in entries:
        if entry in TASK_RECIPES:
            tasks.append(entry)
        elif not own:
            raise ValueError(
                f"--tasks {entry!r}: one of the shipped tasks, {', '.join(TASK_RECIPES)}"
            )
        elif entry.endswith((".yaml", ".yml")) and Path(entry).is_file():
            task = load_recipe(entry).env.task
            OWN_RECIPES[task] = Path(entry).resolve()
            tasks.append(task)
        else:
            raise ValueError(
                f"--tasks {entry!r}: neither a shipped task ({', '.join(TASK_RECIPES)}) nor a "
                "recipe file (.yaml)"
            )
    return tasks


METHODS = ("ours", "rl", "bc")


class _WithDefaults(argparse.ArgumentDefaultsHelpFormatter):
    """--help gives each option's default (the index's commands leave default flags out), but
    not a flag's False nor a None whose help says what it falls back to."""

    def _get_help_string(self, action):
        if action.default in (None, False):
            return action.help
        return super()._get_help_string(action)


def experiment_parser(
    doc: str,
    script: str,
    *,
    own_tasks: bool = True,
    eval_every: int,
    bc_pairs: list[int],
    runs_dir: Path,
    checkpoint_help: str = "env steps between a training point's checkpoints; a rerun "
    "resumes the point",
    eval_help: str = "env steps between a training point's evaluations",
    methods_help: str = "",
) -> argparse.ArgumentParser:
    """The options every experiment script takes, with one meaning in each: the tasks, seeds,
    methods, overrides, BC's dataset sizes, the evaluation and checkpoint periods, where the
    points train, the results file and ``--replot``. A script adds its own and reads them with
    :func:`parse_experiment`."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0], formatter_class=_WithDefaults)
    p.add_argument(
        "--tasks",
        nargs="+",
        default=["FetchReach-v4"],
        help="shipped task ids"
        + (
            ", or recipe files of one's own goal tasks (any gymnasium GoalEnv)" if own_tasks else ""
        ),
    )
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="one point per seed")
    p.add_argument(
        "--methods",
        nargs="+",
        default=list(METHODS),
        help="which methods to run, of ours, rl, bc (space- or comma-separated); the results "
        "file keeps the others' runs" + (f"; {methods_help}" if methods_help else ""),
    )
    p.add_argument("--override", nargs="*", default=[], help="recipe overrides, key=value")
    p.add_argument(
        "--bc-pairs",
        default=",".join(str(n) for n in bc_pairs),
        help="BC's expert pairs (comma-separated)",
    )
    p.add_argument("--eval-every", type=int, default=eval_every, help=eval_help)
    p.add_argument("--checkpoint-every", type=int, default=20_000, help=checkpoint_help)
    p.add_argument(
        "--runs-dir",
        type=Path,
        default=runs_dir,
        help="where the points that train keep their checkpoints and trained policies, one "
        "directory each",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=RESULTS / f"{script}.json",
        help="the results file (its PNG beside it)",
    )
    p.add_argument(
        "--replot",
        action="store_true",
        help="only recompute the ratios and the figure from the runs the results file holds",
    )
    p.set_defaults(script=script, own_tasks=own_tasks)
    return p


def parse_experiment(p: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """``p``'s options, checked: the tasks resolved (a typo is one line, exit 2), the methods a
    set, ``argv`` the command line as given (for the results file's ``command``)."""
    a = p.parse_args(argv)
    a.argv = sys.argv[1:] if argv is None else list(argv)
    a.methods = {m.strip() for given in a.methods for m in given.split(",") if m.strip()}
    unknown = a.methods - set(METHODS)
    if unknown or not a.methods:
        p.error(f"--methods {' '.join(sorted(unknown)) or '(none)'}: one or more of ours, rl, bc")
    try:
        a.tasks = resolve_tasks(a.tasks, own=a.own_tasks)
    except ValueError as err:
        p.error(str(err))
    return a


def recipe_for(task: str, seed: int, overrides=()) -> Recipe:
    path = OWN_RECIPES.get(task, TASK_RECIPES.get(task))
    return load_recipe(path, ["policy.source=train", f"seed={seed}", *overrides])


def episode_steps(recipe: Recipe) -> int:
    """The steps of one episode of the recipe's task (its time limit): the unit that turns env
    steps into the episodes the paper's figures count."""
    return describe_task(recipe.env).episode_steps


def pipeline_evaluator(
    recipe: Recipe,
    instructions: InstructionSet,
    pairs_episodes: int,
    episodes: int,
    pairs: TensorDict | None = None,
) -> Callable:
    """``agent → figures``: the whole pipeline with the agent's current actor — its (g, g′) pairs
    from ``pairs_episodes`` deterministic episodes (or the recorded ``pairs`` of that actor), a
    distance head on ``instructions`` (the recipe's ``distance`` section), the CEM planner — on
    ``episodes`` episodes."""
    low, high = goal_box(recipe.env)
    pairs_env = (
        make_env(recipe.env, seed=Seeds(recipe.seed).pairs, action_frame=recipe.env.action_frame)
        if pairs is None
        else None
    )

    def evaluate(agent) -> dict:
        start = time.perf_counter()
        reached = (
            pairs
            if pairs_env is None
            else goal_pairs(run_episodes(pairs_env, agent.actor, pairs_episodes))
        )
        tuples = build_tuples(instructions, reached, instructions.make_encoder())
        head = train_distance_head(tuples, low, high, recipe.distance, progress=False).head
        planner = recipe_planner(recipe, head, calibrated_threshold(recipe, head, instructions))
        pipe = instruction_pipeline(instructions.make_encoder(), planner, agent.actor)
        m = evaluate_instruction_policy(recipe, instructions, pipe, episodes)
        return {
            "instruction_success_rate": m["success_rate"],
            "stage1_s": time.perf_counter() - start,
        }

    return evaluate


def instruction_evaluator(recipe: Recipe, instructions: InstructionSet, episodes: int) -> Callable:
    """``agent → figures`` for the RL baseline: its encoder → actor on the instructions, by the
    very function that evaluates ours."""

    def evaluate(agent) -> dict:
        policy = TensorDictSequential(instructions.make_encoder(), agent.actor)
        m = evaluate_instruction_policy(recipe, instructions, policy, episodes)
        return {"instruction_success_rate": m["success_rate"]}

    return evaluate


def curve_point(record: dict, steps: int) -> dict:
    """One evaluation (``steps``: an episode's steps): success of the whole instruction-following
    policy; for ours also the success of its stage 2 on true goals (``goal_success_rate``)."""
    return {
        "env_steps": record["env_steps"],
        "episodes": record["env_steps"] // steps,
        "wall_s": record["wall_s"],
        "success_rate": record["instruction_success_rate"],
        "goal_success_rate": record["success_rate"],
    }


def run_ours(
    recipe: Recipe,
    instructions: InstructionSet,
    pairs_episodes: int,
    episodes: int,
    run_dir: Path | None = None,
) -> dict:
    """Stage 2 trained from scratch, the pipeline evaluated at every evaluation point; with
    ``run_dir``, resumable from its checkpoints."""
    seed_everything(recipe.seed)
    evaluate = pipeline_evaluator(recipe, instructions, pairs_episodes, episodes)
    result = train_point(recipe, run_dir, evaluate_with=evaluate)
    return {
        "curve": [curve_point(r, episode_steps(recipe)) for r in result.evals],
        "env_steps": result.env_steps,
        "train_s": result.wall_time_s,
        "steps_per_s": result.env_steps / result.wall_time_s,
        "demonstrations": len(instructions),
        "pairs_episodes_per_point": pairs_episodes,
        "cpu": result.evals[-1]["cpu"],
    }


def run_ours_zoo(recipe: Recipe, instructions: InstructionSet, episodes: int) -> dict:
    """Ours where stage 2 from scratch is beyond the machine: the zoo's policy for the task,
    trained by the task's recipe, at the env steps its index records, and its recorded
    goal-reaching pairs (what ``policy.source: zoo`` uses); the pipeline evaluated once there as
    ``run_ours`` evaluates each of its points."""
    seed_everything(recipe.seed)
    task = recipe.env.task
    env = make_env(recipe.env, seed=recipe.seed)
    agent, _ = load_zoo_policy(task, env)
    env.close()
    env_steps = zoo_entry(task)["env_steps"]
    pairs = load_goal_pairs(zoo_goal_pairs_path(task))
    figures = pipeline_evaluator(recipe, instructions, 0, episodes, pairs)(agent)
    oracle = evaluate_instruction_policy(
        recipe, instructions, oracle_pipeline(agent.actor), episodes
    )
    point = {
        "env_steps": env_steps,
        "wall_s": None,
        "instruction_success_rate": figures["instruction_success_rate"],
        "success_rate": oracle["success_rate"],
    }
    return {
        "curve": [curve_point(point, episode_steps(recipe))],
        "env_steps": env_steps,
        "policy": "zoo",
        "demonstrations": len(instructions),
        "goal_pairs": pairs.shape[0],
    }


def run_rl(
    recipe: Recipe,
    instructions: InstructionSet,
    episodes: int,
    run_dir: Path | None = None,
    eval_set: InstructionSet | None = None,
) -> dict:
    """The RL baseline trained on ``instructions`` (from scratch, or from the recipe's
    ``policy.init_from``), evaluated on ``eval_set`` (default: the same instructions); with
    ``run_dir``, resumable from its checkpoints, and its ``policy.pt`` stays there for a later
    start."""
    seed_everything(recipe.seed)
    result = train_point(
        recipe,
        run_dir,
        instructions=instructions,
        evaluate_with=instruction_evaluator(recipe, eval_set or instructions, episodes),
    )
    return {
        "curve": [curve_point(r, episode_steps(recipe)) for r in result.evals],
        "env_steps": result.env_steps,
        "train_s": result.wall_time_s,
        "steps_per_s": result.env_steps / result.wall_time_s,
        "cpu": result.evals[-1]["cpu"],
    }


def run_bc(recipe: Recipe, instructions: InstructionSet, pairs: int, episodes: int) -> dict:
    seed_everything(recipe.seed)
    data = record_expert(recipe, instructions, pairs)
    if data.expert_success_rate == 0:
        print(
            f"{recipe.env.task}: BC's expert succeeded in none of the episodes its {pairs:,} pairs "
            f"come from, so BC has no success to clone (a point measured before the expert learned)",
            file=sys.stderr,
        )
    result = train_bc(recipe, instructions, data.pairs)
    m = evaluate_instruction_policy(recipe, instructions, result.policy, episodes)
    return {
        "pairs": pairs,
        "success_rate": m["success_rate"],
        "expert_success_rate": data.expert_success_rate,
        "train_s": result.wall_time_s,
        "final_loss": result.final_loss,
    }


def median(xs):
    return statistics.median(xs) if xs else None


def median_curve(runs: list[dict]) -> list[tuple[int, float, float, float]]:
    """(episodes, median, min, max) of success over runs, at the points every run has."""
    by_x: dict[int, list[float]] = {}
    for r in runs:
        for p in r["curve"]:
            by_x.setdefault(p["episodes"], []).append(p["success_rate"])
    return [(x, median(v), min(v), max(v)) for x, v in sorted(by_x.items()) if len(v) == len(runs)]


def first_reaching(curve, target: float):
    """The first episode count whose median success is at least ``target``; None if none."""
    return next((x for x, m, _, _ in curve if m >= target), None)


def not_reached(within, unit: str) -> str:
    """A ratio that has no number: the method ran to ``within`` (episodes, pairs) and never
    matched ours, or it was not run (``within`` empty)."""
    return f"not reached within {within:,} {unit}" if within else "not run"


NEVER = "ours never succeeds: no level to reach"


def reached(curve, target: float):
    """A ratio's episodes to ``target`` on a median curve: the count, else why there is none
    (not reached within the curve's last episodes, not run, or :data:`NEVER`: ours never
    succeeded, and every curve starts at a level of 0)."""
    if target <= 0:
        return NEVER
    x = first_reaching(curve, target)
    return x if x is not None else not_reached(curve[-1][0] if curve else None, "episodes")


def pairs_reaching(bc: dict[int, list[float]], target: float):
    """BC's pairs to ``target`` (the smallest N whose median reaches it), else why none."""
    if target <= 0:
        return NEVER
    n = next((n for n in sorted(bc) if median(bc[n]) >= target), None)
    return n if n is not None else not_reached(max(bc, default=None), "pairs")


def bc_reading(by_pairs: dict, n) -> str:
    """BC's part of a reading: the pairs it took to ours' level (``n``, as
    :func:`pairs_reaching` gives it), else what its largest set reached (``by_pairs``: the
    median success by pairs)."""
    if isinstance(n, int):
        return f"BC {n:,} pairs"
    if n == NEVER:
        return "BC: no level to match"
    return f"BC {n}" + (f" ({by_pairs[max(by_pairs)]:.2f} there)" if by_pairs else "")


def seeds_text(**counts: int) -> str:
    """``RL 3 seeds, ours 1``; ``3 seeds each`` where the counts agree."""
    plural = {n: f"{n} seed{'s' if n != 1 else ''}" for n in counts.values()}
    if len(set(counts.values())) == 1:
        return f"{plural[next(iter(counts.values()))]} each"
    return ", ".join(f"{name} {plural[n]}" for name, n in counts.items())


def ratio(a, b):
    """``a / b`` where both are counts, else None (one of them has no number)."""
    return a / b if isinstance(a, int) and isinstance(b, int) and b else None


def rl_reading(
    ours, rl, target: float, ours_seeds: int, rl_seeds: int, ours_name: str = "ours"
) -> str:
    """The RL comparison in one line, from the median curves: the episodes at which the RL
    baseline reached ours' level (``target``), or what it reached at its budget beside ours.
    Ours never succeeding leaves no level to reach: every curve starts at it. ``ours_name``
    says which of ours the curve is (a policy trained here, the zoo's)."""
    if ours and target <= 0:
        # a curve that rose and fell back ends at 0 too: it did succeed, at no level kept
        ends = "never succeeds by" if all(m <= 0 for _, m, _, _ in ours) else "ends at 0.00 at"
        return (
            f"{ours_name} {ends} {ours[-1][0]:,} episodes: no level for the RL "
            f"baseline to reach ({rl[-1][1]:.2f} at {rl[-1][0]:,})"
            if rl
            else f"{ours_name} {ends} {ours[-1][0]:,} episodes; RL baseline not run"
        )
    rl_ep = first_reaching(rl, target)
    if rl_ep is not None:
        ours_ep = first_reaching(ours, target)
        return f"the RL baseline reaches {target:.2f} at {rl_ep:,} episodes ({ours_name} " + (
            f"at {ours_ep:,})" if ours_ep is not None else "never)"
        )
    if rl:
        return (
            f"at {rl[-1][0]:,} episodes the RL baseline reaches {rl[-1][1]:.2f} "
            f"({ours_name} {ours[-1][1]:.2f}; {seeds_text(RL=rl_seeds, ours=ours_seeds)})"
        )
    return "RL baseline not run"


def say_readings(res: Results) -> None:
    """Each ratio's one-line reading, and where the rest is: the results file's ``ratios``."""
    for key, ratio in res.data.get("ratios", {}).items():
        print(f"{key}: {ratio.get('reading', 'nothing to compare yet')}")
    print(f"(every ratio: 'ratios' in {res.path}; the figure: {res.path.with_suffix('.png')})")


def rl_point(
    task: str, seed: int, a: argparse.Namespace, overrides: list[str], run_dir, train_episodes: int
) -> dict:
    """The RL arm's point at its budget: ``--rl-frames`` env steps, else ``--rl-factor`` x
    ``--budget`` in whole episodes; trained resumably in ``run_dir`` (a checkpoint every
    ``--checkpoint-every``) with ``train_episodes`` goal evaluations, scored as ours is."""
    steps = episode_steps(recipe_for(task, seed, overrides))
    frames = a.rl_frames or int(a.rl_factor * a.budget) // steps * steps
    recipe = recipe_for(
        task,
        seed,
        [
            f"collector.total_frames={frames}",
            f"evaluation.train_episodes={train_episodes}",
            f"checkpoint.every_frames={a.checkpoint_every}",
            *overrides,
        ],
    )
    return {"budget": frames, **run_rl(recipe, load_instructions(recipe), a.eval_episodes, run_dir)}


def legend_below(ax) -> None:
    """The panel's legend under its axes, where no curve can hide behind it (curves rise at
    either end of an episode axis, and BC's at the right of a pairs axis)."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=7, frameon=False)


def with_seeds(label: str, runs: list[dict]) -> str:
    """A legend label with the seeds its curve is the median of: a one-seed curve looks as sure
    as a three-seed one."""
    n = len({r["seed"] for r in runs})
    return f"{label}, {n} seed{'s' if n != 1 else ''}"


def say_not_run(ax, arm: str, color: str, why: str = "not run") -> None:
    """An arm a panel lacks, said in its legend (an empty axis reads as an arm that never
    succeeded; a note on the axes would sit on a curve)."""
    from matplotlib.lines import Line2D

    ax.add_line(Line2D([], [], color=color, ls=":", label=f"{arm}: {why}"))


def draw_bc(ax, runs: list[dict], label: str, ours: tuple[float, str] | None, **axes) -> None:
    """A BC panel: the median success over seeds against the expert pairs N (log scale; the
    seeds' range shaded), ``ours`` = (success, label) as a dashed line, ``axes`` its title
    and x label."""
    bc = bc_by_pairs(runs)
    if bc:
        ns = sorted(bc)
        ax.plot(ns, [median(bc[n]) for n in ns], "o-", color="C2", label=with_seeds(label, runs))
        ax.fill_between(
            ns, [min(bc[n]) for n in ns], [max(bc[n]) for n in ns], color="C2", alpha=0.2
        )
    else:
        say_not_run(ax, "BC", "C2")
    if ours is not None:
        ax.axhline(ours[0], color="C0", ls="--", label=ours[1])
    ax.set(xscale="log", ylabel="success", ylim=(-0.02, 1.02), **axes)


def bc_by_pairs(runs: list[dict]) -> dict[int, list[float]]:
    """BC's success per dataset size N, one value per seed."""
    out: dict[int, list[float]] = {}
    for r in runs:
        out.setdefault(r["pairs"], []).append(r["success_rate"])
    return dict(sorted(out.items()))
