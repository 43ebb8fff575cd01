"""Training from a recipe: the compositions the use cases share, each a table of contents over
the factory floor (:mod:`torchrl_goalmap.training.factories`) that hands every part its own
section and the objects already built.

:func:`train_policy` (stage 2, and the RL baseline with ``instructions``), and behaviour
cloning's three steps (:func:`record_expert`, :func:`train_bc`,
:func:`evaluate_instruction_policy`). Below this floor nothing reads a whole recipe.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path

from torchrl_goalmap.assets import zoo_path
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.collectors.local import busy_cores, make_collector
from torchrl_goalmap.config import Recipe, check_recipe
from torchrl_goalmap.data.instructions import InstructionSet, read_instructions
from torchrl_goalmap.device import resolve_device
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.envs.goal_env import TaskLike
from torchrl_goalmap.envs.guard import env_reports
from torchrl_goalmap.modules.agent import (
    GoalAgent,
    load_policy,
    make_instruction_agent,
    save_policy,
)
from torchrl_goalmap.run_files import POLICY_FILE
from torchrl_goalmap.seeding import Seeds, seed_everything
from torchrl_goalmap.threads import ThreadShare
from torchrl_goalmap.training import bc
from torchrl_goalmap.training.checkpointer import RunCheckpoint
from torchrl_goalmap.training.factories import (
    GoalMethod,
    InstructionMethod,
    agent_shape,
    check_collection,
    make_exploration,
    make_logger,
    make_loss,
    make_training_envs,
    reward_range,
    say_last_batch,
)
from torchrl_goalmap.training.policy import PolicyLoop, PolicyResult, UpdateInfo, Updater, finish
from torchrl_goalmap.training.resume import start_state
from torchrl_goalmap.workflows.defaults import task_of, with_task_defaults

__all__ = [
    "evaluate_instruction_policy",
    "load_instructions",
    "record_expert",
    "train_bc",
    "train_policy",
]


def load_instructions(
    recipe: Recipe, path: str | Path | None = None, *, task: TaskLike | None = None
) -> InstructionSet:
    """The recipe's demonstrations (or those of ``path``), encoded as its ``instructions``
    section says and checked against its task's goals (``task``: the recipe's, described)."""
    return read_instructions(recipe.instructions, task_of(recipe, task), path)


def _say_what_trains(recipe: Recipe, env_steps_done: int) -> None:
    """One line, as training starts, of what a run trains: its loss, its returns and its budget
    (the overrides that made them are in the run's ``recipe.yaml``)."""
    loss, every = recipe.loss, recipe.evaluation.every_frames
    returns = "TD(0)" if loss.n_step == 1 else f"{loss.n_step}-step returns"
    if recipe.buffer.motion_share > 0:
        returns += f", {recipe.buffer.motion_share:g} of each batch by its goal's motion"
    evals = f"an evaluation every {every} env steps" if every > 0 else "an evaluation at the end"
    print(
        f"goalmap: training {recipe.env.task}'s policy with loss.kind={loss.kind}, {returns}, "
        f"from {env_steps_done} to {recipe.collector.total_frames} env steps, {evals}",
        file=sys.stderr,
    )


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

    Task, envs, agent, exploration, loss, updater, buffer, (resume), collector, logger, loop.
    Every ``checkpoint.every_frames`` env steps the whole training state goes to ``run_dir``;
    ``resume=True`` continues from it.

    ``instructions``: train the end-to-end RL baseline on that instruction set instead
    (:class:`~torchrl_goalmap.training.factories.InstructionMethod`: the same factories, loop
    and updates). ``task``: a gymnasium goal env of one's own (an id, a ``GoalTask`` or a
    callable returning the env) instead of the recipe's ``env`` section. ``actor``, ``critic``:
    network factories (``policy.actor``/``policy.critic``). ``logger``: any TorchRL ``Logger``
    (default: the recipe's ``logger`` section). ``callbacks``, ``on_eval``, ``evaluate_with``:
    as :class:`~torchrl_goalmap.training.policy.PolicyLoop` takes them.
    """
    check_recipe(recipe)  # a recipe built or changed in Python is checked as a file's would be
    seeds = Seeds(recipe.seed)
    task = task_of(recipe, task)
    recipe = with_task_defaults(recipe, task)  # counts in its episodes, its success radius
    ccfg = recipe.collector
    check_collection(ccfg, task)

    device = resolve_device(recipe.device)
    seed_everything(seeds.base)
    method = (
        GoalMethod(task)
        if instructions is None
        else InstructionMethod(task, instructions, recipe.buffer)
    )

    envs = method.env_factory(recipe.env, recipe.policy, ccfg.share_model)
    env, eval_env = make_training_envs(envs, seeds)
    shape = agent_shape(recipe.loss, recipe.policy)
    agent = method.make_agent(env, recipe.policy, actor, critic, shape).to(device)
    parts = make_exploration(agent, env, recipe.exploration, device, method.encoder)
    loss = make_loss(agent, recipe.loss, recipe.optim, reward_range(recipe.buffer, task))
    updater = Updater.from_sections(loss, recipe.optim, recipe.loss)
    buffer = method.make_buffer(recipe.buffer, device, recipe.loss)
    checkpoints = RunCheckpoint(run_dir, "train") if run_dir is not None else None
    state = start_state(
        checkpoints if resume else None, recipe.seed, recipe.evaluation.every_frames
    )
    resumed = "resumed_from" in state
    # the learner's thread share, and where envs in any process report what they raise: both
    # set before the collector starts its workers, left in the finally below
    parts_of_run = ExitStack()
    threads = parts_of_run.enter_context(ThreadShare(ccfg.learner_threads, busy_cores(ccfg)))
    reports = parts_of_run.enter_context(env_reports())
    remaining = ccfg.total_frames - state["env_steps"]
    exact = resumed and bool(state.get("collector_saved"))
    collector = (
        make_collector(
            envs,
            seeds.collector(state["env_steps"]),
            parts.collect,
            ccfg,
            ccfg.total_frames if exact else remaining,  # an exact resume restores its count
            env=env,
        )
        if remaining > 0
        else None
    )
    loop = PolicyLoop(
        method,
        agent,
        parts,
        updater,
        buffer,
        eval_env,
        collector_cfg=ccfg,
        evaluation=recipe.evaluation,
        updates_per_batch=recipe.optim.updates_per_batch,
        device=device,
        state=state,
        checkpoints=checkpoints,
        checkpoint_every=recipe.checkpoint.every_frames,
        seed=recipe.seed,
        logger=logger if logger is not None else make_logger(recipe.logger, run_dir),
        callbacks=callbacks,
        on_eval=on_eval,
        evaluate_with=evaluate_with,
        progress=progress,
        threads=threads,
        env_reports=reports,
    )
    if resumed:  # last: every part is built, and nothing built after it may draw
        loop.restore(collector, recipe.logger.backend if logger is None else None)
    say_last_batch(ccfg)
    if progress:
        _say_what_trains(recipe, state["env_steps"])
    try:
        result = loop.run(collector)
        if run_dir is not None:
            finish(
                run_dir,
                method,
                result,
                updater,
                eval_env,
                parts.acting,
                recipe.env.action_frame,
                recipe.evaluation.goal_pairs_episodes,
            )
    finally:
        parts_of_run.close()
        env.close()
        eval_env.close()
    return result


def expert_file(recipe: Recipe):
    """The policy file ``baseline.bc_expert`` names (``zoo``: the task's zoo policy)."""
    source = recipe.baseline.bc_expert
    return zoo_path(recipe.env.task) if source == "zoo" else source


def record_expert(
    recipe: Recipe,
    instructions: InstructionSet,
    pairs: int,
    seed: int | None = None,
    *,
    task: TaskLike | None = None,
) -> bc.ExpertData:
    """:func:`torchrl_goalmap.training.bc.record_expert` with the recipe's expert following
    ``instructions`` in its env and action space (``task``: the recipe's, described)."""
    task = task_of(recipe, task)
    env = make_env(
        task,
        seed=Seeds(recipe.seed).expert if seed is None else seed,
        instructions=instructions,
        action_frame=recipe.env.action_frame,
    )
    try:
        expert, _ = load_policy(
            expert_file(recipe),
            env,
            task.id,
            actor=recipe.policy.actor,
            critic=recipe.policy.critic,
        )
        return bc.record_expert(env, expert.actor, pairs, task.episode_steps)
    finally:
        env.close()


def train_bc(
    recipe: Recipe,
    instructions: InstructionSet,
    data,
    *,
    progress: bool = False,
    run_dir: str | Path | None = None,
    resume: bool = False,
    task: TaskLike | None = None,
) -> bc.BCResult:
    """Behaviour cloning of ``data`` by the recipe's ``baseline`` section, into stage 2's
    actor with the instruction embedding where the goal was (:func:`~torchrl_goalmap.training.
    bc.train_bc`; ``task``: the recipe's, described)."""
    task = task_of(recipe, task)
    env = make_env(task, instructions=instructions, action_frame=recipe.env.action_frame)
    agent = make_instruction_agent(env, instructions.embedding_dim, recipe.policy.num_cells)
    env.close()
    result = bc.train_bc(
        recipe.baseline,
        agent,
        instructions.make_encoder(),
        data,
        seed=recipe.seed,
        progress=progress,
        run_dir=run_dir,
        resume=resume,
    )
    if run_dir is not None:  # the cloned policy, as a policy file the RL baseline's loads alike
        save_policy(
            agent,
            Path(run_dir) / POLICY_FILE,
            task=task.id,
            num_cells=agent.actor.num_cells,
            with_critic=False,
            action_frame=recipe.env.action_frame,
            inputs="instruction",
            baseline="bc",
        )
    return result


def evaluate_instruction_policy(
    recipe: Recipe,
    instructions: InstructionSet,
    policy,
    episodes: int,
    *,
    task: TaskLike | None = None,
) -> dict:
    """Success of an end-to-end policy (encoder → actor) on ``instructions``, in turn, against
    each one's g*: the env's own success (``task``: the recipe's, described)."""
    env = make_env(
        task_of(recipe, task),
        seed=Seeds(recipe.seed).instruction_eval,
        instructions=instructions,
        instruction_order="cycle",
        action_frame=recipe.env.action_frame,
    )
    try:
        return episode_metrics(run_episodes(env, policy, episodes))
    finally:
        env.close()
