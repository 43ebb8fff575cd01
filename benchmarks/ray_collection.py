"""Collection on a local Ray cluster (TorchRL's RayCollector) next to the local
MultiSyncCollector, the learner's update rate, and FetchReach trained with each — in one run.

    python benchmarks/ray_collection.py [--steps 4000] [--rounds 3] [--seeds 0 1 2]

Collection: env steps/s of the training path's collector (exploration policy, a weight push
after every batch as training makes), for the local ``MultiSyncCollector`` with 2 worker
processes and for 1, 2 and 4 remote Ray collectors; ``--rounds`` interleaved rounds, each
variant's median, and the ratio of 2 Ray collectors to the local 2 workers within each round.
Start-up (actor spawn, the first weight push's Gloo rendezvous, the first reset) is not
throughput: the first batch is not timed.

Learner: milliseconds per DDPG update at the FetchPush recipe's batch size, from which the env
steps/s one learner absorbs at the recipe's updates per cycle, and so the number of collectors
that saturates it, follow (``saturation``).

Training: FetchReach from scratch, ``--seeds`` seeds, with the local path (the recipe's
collector) and with ``collector.backend=ray`` (2 remote collectors), ``--train-overrides`` on
both; success against env steps.

``--parts collection`` or ``--parts training`` reruns one part and keeps the other's figures
from the results file.

Writes benchmarks/results/ray_collection.json and .png.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json
from tensordict.nn import TensorDictSequential
from throughput import time_ms

from torchrl_goalmap import keys
from torchrl_goalmap.collectors.distributed import import_ray, ray_init_config
from torchrl_goalmap.collectors.local import make_collector, shutdown_collector
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import EnvFactory, make_env
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.modules.normalizer import NormalizerSnapshot
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.training.policy import Updater
from torchrl_goalmap.workflows.defaults import resolved
from torchrl_goalmap.workflows.train import train_policy

RECIPES = Path(__file__).parents[1] / "recipes"
VARIANTS = {
    "local_multisync_2": ["collector.workers=2"],
    "ray_1": ["collector.backend=ray", "collector.workers=1"],
    "ray_2": ["collector.backend=ray", "collector.workers=2"],
    "ray_4": ["collector.backend=ray", "collector.workers=4"],
}
EPISODES_PER_COLLECTOR = 2  # per batch: 100 env steps per collector


def collection_rate(task: str, overrides: list[str], steps: int) -> float:
    workers = next(int(o.split("=")[1]) for o in overrides if o.startswith("collector.workers="))
    per_batch = 50 * EPISODES_PER_COLLECTOR * workers
    cfg = load_recipe(
        None, [f"env.task={task}", *overrides, f"collector.frames_per_batch={per_batch}"]
    ).collector
    env = make_env(task, seed=0)
    agent = make_agent(env)
    policy = TensorDictSequential(
        agent.actor.collection_copy(NormalizerSnapshot(agent.normalizer)),
        GaussianEpsilonNoise(env.action_spec),
    )
    total = steps + 2 * cfg.frames_per_batch
    collector = make_collector(EnvFactory(task), 0, policy, cfg, total, env=env)
    try:
        it = iter(collector)
        next(it)
        collector.update_policy_weights_(policy)
        n, t0 = 0, time.perf_counter()
        for batch in it:
            n += batch.numel()
            collector.update_policy_weights_(policy)
            if n >= steps:
                break
        return n / (time.perf_counter() - t0)
    finally:
        shutdown_collector(collector)
        env.close()


def learner_update_ms(task: str, recipe_path: Path) -> dict:
    recipe = resolved(load_recipe(recipe_path, ["policy.source=train", "optim.precision=float32"]))
    env = make_env(task, seed=0)
    batch = env.rollout(recipe.buffer.batch_size, break_when_any_done=False)
    batch["next", keys.REWARD] = -torch.ones(recipe.buffer.batch_size, 1)
    agent = make_agent(env, recipe.policy.num_cells)
    updater = Updater.from_sections(
        GoalDDPGLoss(agent.actor, agent.critic), recipe.optim, recipe.loss
    )
    torch.set_num_threads(os.cpu_count() or 1)
    ms = time_ms(lambda: updater.update(batch), repeats=60)
    env.close()
    return {
        "task": task,
        "batch_size": recipe.buffer.batch_size,
        "updates_per_batch": recipe.optim.updates_per_batch,
        "frames_per_batch": recipe.collector.frames_per_batch,
        "torch_threads": torch.get_num_threads(),
        "update_ms": ms,
    }


def training_curve(overrides: list[str], seed: int, frames: int, every: int, episodes: int):
    recipe = load_recipe(
        RECIPES / "fetch_reach.yaml",
        [
            "policy.source=train",
            f"seed={seed}",
            f"collector.total_frames={frames}",
            f"evaluation.every_frames={every}",
            f"evaluation.train_episodes={episodes}",
            "evaluation.goal_pairs_episodes=0",
            *overrides,
        ],
    )
    result = train_policy(recipe, progress=False)
    return {
        "seed": seed,
        "curve": [(e["env_steps"], e["success_rate"]) for e in result.evals],
        "train_s": result.wall_time_s,
    }


def first_reaching(curve, target: float):
    return next((steps for steps, s in curve if s >= target), None)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="FetchReach-v4", help="task of the collection measurement")
    p.add_argument("--steps", type=int, default=4000, help="timed env steps per measurement")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    p.add_argument("--train-frames", type=int, default=3000)
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--target", type=float, default=0.95)
    p.add_argument("--out", type=Path, default=RESULTS / "ray_collection.json")
    p.add_argument("--parts", default="collection,training", help="comma list of the parts to run")
    p.add_argument(
        "--train-overrides", nargs="*", default=[], help="recipe overrides of both training arms"
    )
    a = p.parse_args(argv)
    parts = set(a.parts.split(","))
    if not parts or parts - {"collection", "training"}:
        print(f"ray_collection: --parts {a.parts!r}; valid: collection, training", file=sys.stderr)
        return 2
    command = "python benchmarks/ray_collection.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    result = json.loads(a.out.read_text()) if a.out.exists() else {}
    for key in ("commit", "library", "machine"):
        result.pop(key, None)
    result.setdefault("commands", {})
    if "command" in result:  # a file of both parts in one command
        result["commands"].setdefault("collection", result.pop("command"))

    # One local cluster for every Ray variant, sized for the largest (4 logical CPUs on any
    # machine: Ray schedules by reservation, the OS shares the cores).
    ray = import_ray()
    ray.init(
        **ray_init_config(
            load_recipe(None, ["collector.workers=4", "collector.frames_per_batch=200"]).collector
        )
    )

    if "collection" in parts:
        rounds = []
        for r in range(a.rounds):
            order = list(VARIANTS) if r % 2 == 0 else list(reversed(VARIANTS))
            rates = {name: collection_rate(a.task, VARIANTS[name], a.steps) for name in order}
            rounds.append(rates)
            print(f"round {r}: " + ", ".join(f"{k} {v:.0f}" for k, v in rates.items()), flush=True)
        collection = {
            name: {
                "median_steps_per_s": statistics.median(x[name] for x in rounds),
                "per_round": [x[name] for x in rounds],
            }
            for name in VARIANTS
        }
        ratio = statistics.median(x["ray_2"] / x["local_multisync_2"] for x in rounds)

        learner = learner_update_ms("FetchPush-v4", RECIPES / "fetch_push.yaml")
        cycle_s = learner["updates_per_batch"] * learner["update_ms"] / 1000
        learner_rate = learner["frames_per_batch"] / cycle_s
        per_collector = collection["ray_1"]["median_steps_per_s"]
        saturation = {
            "learner_env_steps_per_s": learner_rate,
            "one_ray_collector_env_steps_per_s": per_collector,
            "collectors_to_saturate_one_learner": learner_rate / per_collector,
            "note": "learner rate = frames_per_batch / (updates_per_batch x update time); a "
            "FetchReach collector's rate stands in for one core's (a Push step costs more)",
        }
        result.update(
            task=a.task,
            collection=collection,
            ray_2_over_local_multisync_2=ratio,
            learner=learner,
            saturation=saturation,
        )
        result["commands"]["collection"] = command

    if "training" in parts:
        training = {}
        for name, overrides in (
            ("local", []),
            ("ray_2", ["collector.backend=ray", "collector.workers=2"]),
        ):
            runs = [
                training_curve(
                    [*a.train_overrides, *overrides],
                    s,
                    a.train_frames,
                    a.eval_every,
                    a.eval_episodes,
                )
                for s in a.seeds
            ]
            reach = [first_reaching(run["curve"], a.target) for run in runs]
            finite = sorted(x if x is not None else float("inf") for x in reach)
            median_reach = finite[len(finite) // 2]
            training[name] = {
                "runs": runs,
                "first_reaching_target": reach,
                "median_first_reaching_target": None
                if median_reach == float("inf")
                else median_reach,
            }
            print(name, reach, flush=True)
        result["training"] = {
            "target": a.target,
            "frames": a.train_frames,
            "overrides": a.train_overrides,
            **training,
        }
        result["commands"]["training"] = command
    ray.shutdown()

    out = write_json(a.out.name, result)
    if "collection" in result and "training" in result:
        plot(result, out.with_suffix(".png"))
    print(out, f"ray_2 / local_multisync_2 = {result.get('ray_2_over_local_multisync_2', 0):.2f}")
    return 0


def plot(result: dict, path: Path) -> None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    names = list(result["collection"])
    left.bar(names, [result["collection"][n]["median_steps_per_s"] for n in names])
    for i, n in enumerate(names):
        left.scatter(
            [i] * len(result["collection"][n]["per_round"]),
            result["collection"][n]["per_round"],
            color="k",
            s=8,
        )
    left.set(
        title=f"{result['task']} collection (ray_2 / local = {result['ray_2_over_local_multisync_2']:.2f})",
        ylabel="env steps/s",
    )
    for name, color in (("local", "C0"), ("ray_2", "C1")):
        for run in result["training"][name]["runs"]:
            x, y = zip(*run["curve"], strict=True)
            right.plot(
                x,
                y,
                color=color,
                alpha=0.7,
                label=name if run["seed"] == result["training"][name]["runs"][0]["seed"] else None,
            )
    right.axhline(result["training"]["target"], color="grey", ls="--", lw=0.8)
    right.set(title="FetchReach training", xlabel="env steps", ylabel="success", ylim=(-0.02, 1.02))
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
