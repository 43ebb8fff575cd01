"""CEM goal search against a dense grid search of the same distance head, and its latency.

    python benchmarks/cem_search.py [--run runs/demo] [--instructions 200]
        [--population N] [--elites K] [--first-population N0] [--threads T]

Without ``--run``, the distance head is trained here on synthetic goal-reaching data (a policy
that lands 2 cm short in x, 5 mm noise) for ``--instructions`` numeric instructions whose codes
are an invertible map of their goals. With ``--run DIR``, the head and demonstrations of that
run directory are used. CEM settings are the recipe defaults unless given. Latency is measured
twice per batch size: as ``make_planner`` builds it from the recipe's planner section (its
tolerance stop; how many iterations ran is reported), and with every iteration run (no
tolerance stop). Planning the largest batch twice with the same planner seed, torch's
generator drawn from in between, checks that the defaults are deterministic. Writes
benchmarks/results/cem_search.json and cem_search.png.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json
from tensordict import TensorDict

from torchrl_goalmap import keys
from torchrl_goalmap.config import DistanceConfig, PlannerConfig
from torchrl_goalmap.data.instructions import NUMERIC, InstructionSet
from torchrl_goalmap.envs import goal_box
from torchrl_goalmap.modules.planner import CEMGoalPlanner, make_planner
from torchrl_goalmap.seeding import Seeds
from torchrl_goalmap.training.distance import build_tuples, train_distance_head

SEED = Seeds(0).planner  # a recipe's planner seed at the default seed


def synthetic_head(n_instructions: int, low, high, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    goals = low + (high - low) * torch.rand(n_instructions, 3, generator=g)
    mix = torch.tensor([[2.0, -1.0, 0.5], [0.3, 1.5, -0.7], [-0.4, 0.2, 1.8]])
    codes = (
        (goals - (low + high) / 2) / ((high - low) / 2) @ mix.T
    )  # invertible, unknown to the model
    iset = InstructionSet(NUMERIC, codes.tolist(), codes, goals)
    asked = low + (high - low) * torch.rand(400, 3, generator=g)
    reached = asked - torch.tensor([0.02, 0.0, 0.0]) + 0.005 * torch.randn(400, 3, generator=g)
    pairs = TensorDict({"asked_goal": asked, "reached_goal": reached}, [400])
    tuples = build_tuples(iset, pairs, iset.make_encoder())
    head = train_distance_head(tuples, low, high, DistanceConfig(steps=4000), progress=False).head
    return head, iset


def run_head(run_dir: str):
    from pathlib import Path

    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.data.instructions import load_demonstrations
    from torchrl_goalmap.modules.distance_head import load_distance_head
    from torchrl_goalmap.run_files import DISTANCE_FILE

    recipe = load_recipe(Path(run_dir) / "recipe.yaml")
    iset = load_demonstrations(recipe.instructions.demonstrations)
    return load_distance_head(Path(run_dir) / DISTANCE_FILE, iset), iset, recipe.env.task


@torch.no_grad()
def grid_optimum(head, embedding, low, high, points: int = 41, refine: int = 21):
    """Coarse grid over the box, then a finer grid around the coarse optimum."""

    def search(lo, hi, n):
        axes = [torch.linspace(lo[i].item(), hi[i].item(), n) for i in range(3)]
        grid = torch.cartesian_prod(*axes)
        d = head.distance(embedding.expand(grid.shape[0], -1), grid).squeeze(-1)
        return grid[d.argmin()], d.min()

    best, _ = search(low, high, points)
    step = (high - low) / (points - 1)
    return search(torch.maximum(best - 2 * step, low), torch.minimum(best + 2 * step, high), refine)


def plot(result: dict, path) -> None:
    """The goal errors' histogram and the latencies of a cem_search.json result."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    errors = result["goal_error_to_grid_mm"].get("all")
    if errors is not None:
        axes[0].hist(errors, bins=30)
    else:
        axes[0].text(0.5, 0.5, "per-instruction errors not recorded", ha="center")
    axes[0].axvline(5, color="red", ls="--")
    axes[0].set_xlabel("‖CEM goal − grid optimum‖ (mm)")
    axes[0].set_ylabel("instructions")
    latency, latency_full = result["latency_ms"], result["latency_all_iterations_ms"]
    xs = [int(b) for b in latency]
    axes[1].loglog(xs, list(latency.values()), marker="o", label="make_planner defaults")
    axes[1].loglog(
        xs,
        list(latency_full.values()),
        marker="s",
        label=f"all {result['planner']['iterations']} iterations",
    )
    axes[1].axhline(300, color="red", ls="--", lw=0.8)
    axes[1].legend()
    axes[1].set_xlabel("instructions planned at once")
    axes[1].set_ylabel("latency (ms, median)")
    axes[1].grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def latency_ms(planner, embeddings, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        planner.plan(embeddings)
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", default=None, help="run directory whose distance head to search")
    parser.add_argument("--task", default="FetchReach-v4")
    parser.add_argument("--instructions", type=int, default=200)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 16, 256, 1024])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--population", type=int, default=None)
    parser.add_argument("--elites", type=int, default=None)
    parser.add_argument("--first-population", type=int, default=None)
    parser.add_argument("--out-name", default="cem_search", help="results file stem")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)

    if args.run:
        head, iset, task = run_head(args.run)
    else:
        task = args.task
        low, high = goal_box(task)
        head, iset = synthetic_head(args.instructions, low, high)
    low, high = goal_box(task)
    cfg = PlannerConfig()
    for name in ("population", "elites", "first_population"):
        if getattr(args, name) is not None:
            setattr(cfg, name, getattr(args, name))

    def planner_with(time_budget_s, tolerance):
        return CEMGoalPlanner(
            head,
            low,
            high,
            population=cfg.population,
            elites=cfg.elites,
            first_population=cfg.first_population,
            iterations=cfg.iterations,
            time_budget_s=time_budget_s,
            tolerance=tolerance,
            seed=SEED,
        )

    planner = planner_with(10.0, cfg.tolerance)
    embeddings = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [len(iset)]))[
        keys.INSTRUCTION_EMBEDDING
    ]

    cem_goals, cem_dist = planner.plan(embeddings)
    errors, gaps = [], []
    for i in range(len(iset)):
        grid_goal, grid_dist = grid_optimum(head, embeddings[i : i + 1], low, high)
        errors.append((cem_goals[i] - grid_goal).norm().item())
        gaps.append((cem_dist[i, 0] - grid_dist).item())
    within = sum(e <= 0.005 for e in errors) / len(errors)

    # Latency as the pipeline uses it: make_planner over the recipe's planner section.
    timed = make_planner(head, cfg, low, high, None, SEED)
    full = planner_with(float("inf"), 0.0)
    latency, iterations_run, latency_full = {}, {}, {}
    for b in args.batch_sizes:
        emb = embeddings[torch.randint(len(iset), (b,))]
        latency_ms(timed, emb, 3)  # warm-up
        latency[str(b)] = latency_ms(timed, emb, 50 if b <= 16 else 10)
        iterations_run[str(b)] = timed.last_iterations  # < iterations: stopped by T_S or tolerance
        latency_full[str(b)] = latency_ms(full, emb, 50 if b <= 16 else 10)
        print(
            f"batch {b}: {latency[str(b)]:.2f} ms with the defaults ({iterations_run[str(b)]} "
            f"iterations), "
            f"{latency_full[str(b)]:.2f} ms for all {cfg.iterations}",
            flush=True,
        )

    # The defaults plan without a time budget: the same seed gives the same goals, bit for bit,
    # whatever drew from torch's generator in between.
    emb = embeddings[torch.randint(len(iset), (max(args.batch_sizes),))]
    first = timed.plan(emb)
    torch.rand(1000)
    again = timed.plan(emb)
    deterministic = all(torch.equal(a, b) for a, b in zip(first, again, strict=True))

    path = write_json(
        f"{args.out_name}.json",
        {
            "command": "python benchmarks/cem_search.py "
            + " ".join(sys.argv[1:] if argv is None else argv),
            "task": task,
            "head": args.run or "synthetic",
            "instructions": len(iset),
            "planner": vars(cfg),
            "torch_threads": args.threads,
            "within_5mm_fraction": within,
            "goal_error_to_grid_mm": {
                "median": 1000 * statistics.median(errors),
                "max": 1000 * max(errors),
                "all": [1000 * e for e in errors],
            },
            "distance_gap_to_grid": {"median": statistics.median(gaps), "max": max(gaps)},
            "latency_ms": latency,
            "deterministic": deterministic,
            "iterations_run": iterations_run,
            "latency_all_iterations_ms": latency_full,
        },
    )

    plot(json.loads(path.read_text()), RESULTS / f"{args.out_name}.png")
    print(f"wrote {path}: within_5mm_fraction={within:.3f}, latency_ms={latency}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
