"""What an exact resume adds to a training run, part by part, on the FetchPush recipe's layout.

    python benchmarks/resume_cost.py [--recipe recipes/fetch_push.yaml] [--repeats 50]

A checkpoint that resumes to the bit holds, beyond the weights and the buffer, each collector
env's state before its latest reset, each collector process's generators, the evaluation env's
state and this process's generators. Two costs follow, timed here one by one:

- at every env reset, in the collector processes: taking the env's state (``env_state``: its
  generators as JSON, ``mj_getState``), once per episode;
- at every checkpoint, in the learner: ``collector.state_dict()`` (a round trip to each worker),
  the evaluation env's state and this process's generators.

Each is set against the recipe's own time per env step, taken from ``--steps-per-s`` (default:
the ``after`` tree of ``results/training_speed_exact_resume.json``, measured on this machine):
the share of training time at a checkpoint every ``--every`` env steps. Whole-run timings on a
shared two-core machine move ±15 % from round to round; these parts are small enough that
only a part-by-part account can say how small. Writes benchmarks/results/resume_cost.json and
its plot.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json

from torchrl_goalmap.collectors.local import make_collector, shutdown_collector
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import EnvFactory, as_task, make_env
from torchrl_goalmap.envs.snapshot import env_state, process_rng_state, resumable_envs
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.record import cpu_model
from torchrl_goalmap.seeding import Seeds
from torchrl_goalmap.training.factories import make_exploration, make_training_envs

ROOT = Path(__file__).resolve().parent.parent


def plot(result: dict, path) -> None:
    """resume_cost.png from a resume_cost.json result."""
    per = result["per_checkpoint_ms"]
    names = [
        "env state\nper reset",
        "collector\nstate_dict",
        "eval env\nstate",
        "process\ngenerators",
    ]
    values = [
        result["per_reset_env_state_ms"],
        per["collector_state_dict"],
        per["evaluation_env_state"],
        per["process_generators"],
    ]
    fig, ax = plt.subplots(figsize=(5.2, 3.0))
    ax.bar(names, values, color="C0")
    ax.set_ylabel("ms (median)")
    ax.set_title(
        f"exact resume: {100 * result['share_of_training_time']['total']:.2f} % of training time "
        f"({result['machine_cpu']})",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipe", default="recipes/fetch_push.yaml")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--every", type=int, default=1000, help="env steps between checkpoints")
    p.add_argument("--steps-per-s", type=float, default=None)
    a = p.parse_args(argv)
    recipe = load_recipe(ROOT / a.recipe if not Path(a.recipe).is_file() else a.recipe)
    task = as_task(recipe.env)
    steps_per_s = a.steps_per_s
    if steps_per_s is None:
        speed = json.loads((RESULTS / "training_speed_exact_resume.json").read_text())
        steps_per_s = speed["steps_per_s"]["after"]

    # at every reset, in a collector process: the env's state before it
    env = make_env(recipe.env, seed=0, resumable=True)
    env.rollout(task.episode_steps, break_when_any_done=False)
    gym_env = resumable_envs(env)[0].env
    reset_s = median_s(lambda: env_state(gym_env), a.repeats)

    # at every checkpoint, in the learner
    seeds = Seeds(recipe.seed)
    envs = EnvFactory(task, recipe.env.action_frame, recipe.policy.grasped_start)
    train_env, eval_env = make_training_envs(envs, seeds)
    eval_env.reset()
    agent = make_agent(train_env, recipe.policy.num_cells)
    parts = make_exploration(agent, train_env, recipe.exploration, torch.device("cpu"))
    collector = make_collector(
        envs, seeds.collector(0), parts.collect, recipe.collector, 10**9, env=train_env
    )
    next(iter(collector))  # one batch: every worker env has reset since it started
    state_dict_s = median_s(collector.state_dict, a.repeats)
    eval_s = median_s(lambda: resumable_envs(eval_env)[0].state_now(), a.repeats)
    rng_s = median_s(process_rng_state, a.repeats)
    shutdown_collector(collector)

    envs = recipe.collector.workers * recipe.collector.envs_per_worker
    step_s = 1.0 / steps_per_s
    # resets run in the workers, in parallel with each other: per env step of the whole run,
    # each worker pays one capture per episode of each of its envs
    per_step_reset_s = reset_s * recipe.collector.envs_per_worker / (task.episode_steps * envs)
    checkpoint_s = state_dict_s + eval_s + rng_s
    result = {
        "command": "python benchmarks/resume_cost.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "recipe": a.recipe,
        "machine_cpu": cpu_model(),
        "training_steps_per_s": steps_per_s,
        "per_reset_env_state_ms": 1e3 * reset_s,
        "per_checkpoint_ms": {
            "collector_state_dict": 1e3 * state_dict_s,
            "evaluation_env_state": 1e3 * eval_s,
            "process_generators": 1e3 * rng_s,
        },
        "share_of_training_time": {
            "resets": per_step_reset_s / step_s,
            f"checkpoints_every_{a.every}": checkpoint_s / (a.every * step_s),
        },
    }
    result["share_of_training_time"]["total"] = sum(result["share_of_training_time"].values())
    path = write_json("resume_cost.json", result)
    plot(json.loads(path.read_text()), RESULTS / "resume_cost.png")
    print(json.dumps(result, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
