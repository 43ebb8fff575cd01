"""What the use cases share: where a policy's files are, fitting and planning stage 1 from a
recipe, and following a list of instructions with the pipeline and the oracle.

``evaluate``, ``adapt`` and ``follow`` each compose these; none calls another use case.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import yaml
from tensordict import TensorDict

from torchrl_goalmap import keys
from torchrl_goalmap.assets import zoo_goal_pairs_path, zoo_path
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.config import Recipe
from torchrl_goalmap.data.goal_pairs import load_goal_pairs
from torchrl_goalmap.data.instructions import (
    InstructionSet,
    demonstrations_file,
    resolve_demos_path,
)
from torchrl_goalmap.device import resolve_device
from torchrl_goalmap.envs import GoalTask, make_env
from torchrl_goalmap.envs.action_spaces import hold_action
from torchrl_goalmap.envs.goal_env import restart_cycle
from torchrl_goalmap.errors import ConfigError, GoalmapError
from torchrl_goalmap.modules.agent import check_action_frame, load_policy
from torchrl_goalmap.modules.distance_head import DistanceHead
from torchrl_goalmap.modules.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.modules.planner import CEMGoalPlanner, make_planner, refusal_threshold
from torchrl_goalmap.run_files import GOAL_PAIRS_FILE, POLICY_FILE, RECIPE_FILE, SUMMARY_FILE
from torchrl_goalmap.seeding import Seeds
from torchrl_goalmap.training.distance import (
    DistanceResult,
    build_tuples,
    retrain_instruction_halves,
    train_distance_head,
    train_distance_heads,
)
from torchrl_goalmap.workflows.defaults import task_of, with_task_defaults


def policy_files(source: str, task: str) -> tuple[Path, Path]:
    """(policy file, goal-pairs file) of ``"zoo"`` or of a run directory."""
    if source == "zoo":
        return zoo_path(task), zoo_goal_pairs_path(task)
    run = Path(source)
    return run / POLICY_FILE, run / GOAL_PAIRS_FILE


def fit_distance_head(
    recipe: Recipe,
    instructions: InstructionSet,
    pairs_file: Path,
    logger=None,
    progress: bool = False,
    task: GoalTask | None = None,
) -> DistanceResult:
    """Stage 1 from the demonstrations and the policy's stored (g, g′) pairs."""
    low, high = task_of(recipe, task).box
    return train_distance_head(
        distance_tuples(instructions, load_goal_pairs(pairs_file)),
        low,
        high,
        recipe.distance,
        logger=logger,
        progress=progress,
        device=resolve_device(recipe.device),
    )


def distance_tuples(instructions: InstructionSet, pairs) -> TensorDict:
    """Stage 1's training tuples: every (g, g′) pair crossed with every demonstration, the
    instructions encoded by the set's own encoder."""
    return build_tuples(instructions, pairs, instructions.make_encoder())


def fit_distance_heads(
    recipe: Recipe,
    instruction_sets: list[InstructionSet],
    pairs_file: Path,
    head: DistanceHead | None = None,
    task: GoalTask | None = None,
) -> list[DistanceHead]:
    """One head per instruction set on the same (g, g′) pairs. With a separable ``head``
    trained on the same pairs: copies of it, each with its instruction half retrained on its
    set (:func:`~torchrl_goalmap.training.distance.retrain_instruction_halves`); else whole
    heads trained together (:func:`~torchrl_goalmap.training.distance.train_distance_heads`),
    or one after another where the sets' embeddings differ in width or number."""
    pairs = load_goal_pairs(pairs_file)
    sets = [distance_tuples(s, pairs) for s in instruction_sets]
    low, high = task_of(recipe, task).box
    device = resolve_device(recipe.device)
    alike = len({t[keys.INSTRUCTION_EMBEDDING].shape[-1] for t in sets}) == 1
    if alike and head is not None and head.module.output == "separable":
        if len({len(s) for s in instruction_sets}) == 1:
            return retrain_instruction_halves(head, sets, recipe.distance, device=device)
    if not alike:
        return [
            train_distance_head(t, low, high, recipe.distance, progress=False, device=device).head
            for t in sets
        ]
    return [r.head for r in train_distance_heads(sets, low, high, recipe.distance, device=device)]


def check_head_instructions(head_dir: Path, recipe: Recipe) -> None:
    """A head taken from ``head_dir`` (``--distance-from``) reads the instructions it was fitted
    on: where the directory says which (an ``adapt`` summary, a run's ``recipe.yaml``) and the
    recipe reads others, one line naming the overrides that read the head's."""
    head_dir = Path(head_dir)
    section = None
    try:
        if (head_dir / SUMMARY_FILE).is_file():  # an adapt directory's
            section = json.loads((head_dir / SUMMARY_FILE).read_text()).get("instructions_section")
        if section is None and (head_dir / RECIPE_FILE).is_file():  # a run directory's
            section = (yaml.safe_load((head_dir / RECIPE_FILE).read_text()) or {}).get(
                "instructions"
            )
    except (ValueError, yaml.YAMLError, AttributeError):
        return  # a file of another kind says nothing of the head's instructions
    if not isinstance(section, dict):
        return
    now, task = recipe.instructions, recipe.env.task
    differ = []
    if "demonstrations" in section:
        typed, head_file = _demonstrations_named(section["demonstrations"], task)
        if head_file != _demonstrations_named(now.demonstrations, task)[1]:
            differ.append(f"instructions.demonstrations={typed}")
    if "encoder" in section and section["encoder"] != now.encoder:
        differ.append(f"instructions.encoder={section['encoder']}")
    if differ:
        raise ConfigError(
            f"the distance head in {str(head_dir)!r} was fitted on other instructions than this "
            f"recipe reads ({now.demonstrations!r}, encoder {now.encoder!r}); add "
            f"{' '.join(differ)} to read the head's"
        )


def _demonstrations_named(value, task: str) -> tuple:
    """A recipe's ``instructions.demonstrations`` as one would type it (``''``: the task's
    bundled places, by their file's name) and the file it reads (the value itself where it
    names none)."""
    try:
        typed = demonstrations_file(value, task)
        return typed, resolve_demos_path(typed).resolve()
    except (GoalmapError, TypeError):
        return value, value


def demonstration_embeddings(instructions: InstructionSet) -> torch.Tensor:
    """The instruction embeddings of a set's own demonstrations."""
    td = TensorDict({keys.INSTRUCTION: instructions.codes}, [len(instructions)])
    return instructions.make_encoder()(td)[keys.INSTRUCTION_EMBEDDING]


def calibrated_threshold(
    recipe: Recipe,
    head: DistanceHead,
    instructions: InstructionSet,
    task: GoalTask | None = None,
) -> float | None:
    """The refusal threshold the recipe's ``planner`` section asks for, calibrated on
    ``instructions`` where it says so."""
    task = task_of(recipe, task)
    low, high = task.box
    embeddings = demonstration_embeddings(instructions)
    planner_cfg = with_task_defaults(recipe, task).planner  # its refusal floor
    return refusal_threshold(head, planner_cfg, low, high, embeddings, Seeds(recipe.seed).planner)


def recipe_planner(
    recipe: Recipe, head: DistanceHead, threshold: float | None, task: GoalTask | None = None
) -> CEMGoalPlanner:
    """The recipe's planner over ``head``, both on the recipe's device, with the recipe's
    planner seed: a plan is the same in ``evaluate``, ``follow`` and ``adapt``."""
    low, high = task_of(recipe, task).box
    head = head.to(resolve_device(recipe.device))
    return make_planner(head, recipe.planner, low, high, threshold, Seeds(recipe.seed).planner)


def plan_instructions(
    train_set: InstructionSet, planner: CEMGoalPlanner, instructions: list
) -> list[dict]:
    """Encodes and plans each instruction (encoded like ``train_set``): chosen goal, predicted
    distance and the planner's verdict; one it cannot encode at all is not understood."""
    rows = [{"instruction": i} for i in instructions]
    encodable = [r for r in rows if train_set.understands(r["instruction"])]
    for r in rows:
        r["understood"] = False  # cannot even be encoded: an unknown word, a wrong-size code
    if encodable:
        probe = train_set.subset(
            [r["instruction"] for r in encodable],
            [[0.0] * train_set.goals.shape[-1]] * len(encodable),
        )
        td = probe.make_encoder()(TensorDict({keys.INSTRUCTION: probe.codes}, [len(probe)]))
        planner.reset_plan()
        td = planner(td)
        planner.reset_plan()
        for r, goal, dist, ok in zip(
            encodable, td[keys.GOAL], td[keys.DISTANCE], td[keys.UNDERSTOOD], strict=True
        ):
            r.update(
                chosen_goal=goal.tolist(),
                predicted_distance=dist.item(),
                understood=bool(ok.item()),
            )
    return rows


def evaluate_instructions(
    recipe: Recipe,
    instructions: InstructionSet,
    planner: CEMGoalPlanner,
    policy_file,
    episodes: int,
    *,
    seed: int,
    oracle: bool = True,
    render_episodes: int = 0,
    task: GoalTask | None = None,
) -> dict:
    """The pipeline follows ``instructions`` (each with its demonstrated g*, the env's real goal)
    for ``episodes`` deterministic episodes, instruction ``i`` in episodes ``i, i + n, …``;
    with ``oracle``, the same actor given g* follows them on the same seeds.

    Returns the success rate (the env's own, the final step's), the mean planned-goal error
    ‖ĝ − g*‖, ``per_instruction`` rows (its episodes' success rate and goal error, and the plan,
    the planner's verdict and the goal reached in its first episode), and with
    ``render_episodes`` the first episodes' frames under ``"frames"``. ``evaluate``, ``adapt``
    and ``follow`` all follow instructions through this one loop.
    """
    task = task_of(recipe, task)
    env_kwargs = dict(
        instructions=instructions,
        instruction_order="cycle",
        action_frame=recipe.env.action_frame,
        render_mode="rgb_array" if render_episodes else None,
    )
    check_action_frame(policy_file, recipe.env.action_frame)  # evaluate, adapt, follow alike
    env = make_env(task, seed=seed, **env_kwargs)
    agent, _ = load_policy(
        policy_file, env, task.id, actor=recipe.policy.actor, critic=recipe.policy.critic
    )
    frames: list = []
    gym_env = env.base_env.gym_env

    def render():
        frames.append(gym_env.render())

    still = hold_action(env) if not recipe.env.hold_action else torch.tensor(recipe.env.hold_action)
    if still.numel() != env.action_spec.shape[-1]:
        raise ConfigError(
            f"recipe key 'env.hold_action': {recipe.env.hold_action} has {still.numel()} values; "
            f"the policy acts with {env.action_spec.shape[-1]}"
        )
    pipeline = instruction_pipeline(
        instructions.make_encoder(), planner, agent.actor, hold_action=still
    )
    rollouts: list = []
    restart_cycle(env)  # instruction i in episode i: building the env reset it once
    for i in range(episodes):  # one at a time: only the first are rendered
        rollouts.extend(
            run_episodes(env, pipeline, 1, frame=render if i < render_episodes else None)
        )
    env.close()
    result = episode_metrics(rollouts)
    n = len(instructions)
    rows = []
    for i in range(min(n, episodes)):
        mine = rollouts[i::n]
        first = mine[0]
        rows.append(
            {
                "instruction": instructions.instructions[i],
                "target_goal": instructions.goals[i].tolist(),
                "chosen_goal": first[keys.GOAL][0].tolist(),
                "predicted_distance": first[keys.DISTANCE][0].item(),
                "understood": bool(first[keys.UNDERSTOOD][0].item()),
                "reached_goal": first["next", keys.ACHIEVED_GOAL][-1].tolist(),
                **episode_metrics(mine),
            }
        )
    result["per_instruction"] = rows
    if oracle:
        oracle_env = make_env(task, seed=seed, **env_kwargs)  # the same env as the pipeline's
        restart_cycle(oracle_env)
        given = run_episodes(oracle_env, oracle_pipeline(agent.actor), episodes)
        oracle_env.close()
        result["oracle_success_rate"] = episode_metrics(given)["success_rate"]
        result["oracle_per_instruction"] = [
            episode_metrics(given[i::n])["success_rate"] for i in range(min(n, episodes))
        ]
    if render_episodes:
        result["frames"] = frames
    return result


def plan_and_follow(
    recipe: Recipe,
    instructions: InstructionSet,
    head: DistanceHead,
    policy_file,
    episodes: int,
    *,
    oracle: bool = True,
    render_episodes: int = 0,
    task: GoalTask | None = None,
) -> tuple[CEMGoalPlanner, dict]:
    """The recipe's planner over ``head`` (its refusal threshold calibrated on
    ``instructions`` where the recipe says so) and :func:`evaluate_instructions` with it, on
    the recipe's instruction-evaluation seed, as ``goalmap evaluate`` follows a run's
    instructions. The planner draws from its own generator, seeded from the recipe's seed."""
    task = task_of(recipe, task)
    threshold = calibrated_threshold(recipe, head, instructions, task)
    planner = recipe_planner(recipe, head, threshold, task)
    metrics = evaluate_instructions(
        recipe,
        instructions,
        planner,
        policy_file,
        episodes,
        seed=Seeds(recipe.seed).instruction_eval,
        oracle=oracle,
        render_episodes=render_episodes,
        task=task,
    )
    return planner, metrics


def evaluate_lines(
    recipe: Recipe,
    train_set: InstructionSet,
    planner: CEMGoalPlanner,
    policy_file,
    lines: list,
    episodes_per_instruction: int,
    task: GoalTask | None = None,
) -> dict:
    """An evaluation file's lines ``(instruction, g* or None)``, encoded like ``train_set``: each
    line is planned; the lines with a goal are followed (:func:`evaluate_instructions`); those
    without one should be refused. A line planned but refused, or that cannot be encoded,
    counts as a failure. Its ``per_instruction`` rows use ``evaluate``'s names (``target_goal``,
    ``success_rate``), the target ``None`` on a line that should be refused."""
    rows = plan_instructions(train_set, planner, [instruction for instruction, _ in lines])
    follow, refuse = [], []
    for row, (_, goal) in zip(rows, lines, strict=True):
        row["target_goal"] = goal
        (follow if goal is not None else refuse).append(row)
    to_run = [r for r in follow if train_set.understands(r["instruction"])]
    oracle = None
    if to_run:
        subset = train_set.subset(
            [r["instruction"] for r in to_run], [r["target_goal"] for r in to_run]
        )
        run = evaluate_instructions(
            recipe,
            subset,
            planner,
            policy_file,
            len(to_run) * episodes_per_instruction,
            seed=Seeds(recipe.seed).follow,
            task=task,
        )
        oracle = run["oracle_success_rate"]
        for r, ran in zip(to_run, run["per_instruction"], strict=True):
            r["success_rate"] = ran["success_rate"] if r["understood"] else 0.0
    for r in follow:
        r.setdefault("success_rate", 0.0)
    errors = [
        torch.tensor(r["chosen_goal"]).sub(torch.tensor(r["target_goal"])).norm().item()
        for r in follow
        if "chosen_goal" in r
    ]
    return {
        "success_rate": sum(r["success_rate"] for r in follow) / max(len(follow), 1),
        # the oracle follows the same lines (those the vocabulary can encode) given g*
        "oracle_success_rate": oracle if oracle is not None else 0.0,
        "goal_error_m": sum(errors) / len(errors) if errors else None,
        "rejected": {
            "out_of_domain": sum(not r["understood"] for r in refuse),
            "out_of_domain_total": len(refuse),
            "valid": sum(not r["understood"] for r in follow),
            "valid_total": len(follow),
        },
        "per_instruction": rows,
    }
