"""One DDPG update of torchrl_goalmap next to plain PyTorch with every goalmap choice, update by
update: the finer A/B behind throughput.py's cycle timings.

    python benchmarks/update_pairs.py [--batch-sizes 8,256] [--pairs 400] [--threads 1] [--out-name N]

Three updates on the same batch, timed one after another in each of ``--pairs`` rounds (every
other round in reverse order), a target update every 40 rounds (not timed), Python's cyclic
garbage collector off:

* ``goalmap``: ``Updater.update``;
* ``plain_torch_as_goalmap``: throughput.py's plain PyTorch with one fused Adam, one backward,
  in-place ReLUs, the normaliser and TD target in place (its update is held equal to goalmap's
  in benchmarks/tests/test_harness.py);
* ``plain_code_on_goalmap_networks``: the same plain code run on an actor, critic, target
  networks and Adam that goalmap builds (another set than the ``goalmap`` variant trains, so
  that every set sees as many updates): it separates what goalmap's networks and optimiser cost
  from what its code around them costs.

A shared machine's load only ever slows a call down, so beside the median of the paired ratios
the minima's ratio is reported (quartiles are not: under this VM's bursts an update's times are
bimodal, and a quartile can fall in either mode). At batch 8 the arithmetic is small and
the difference is Python overhead. Writes benchmarks/results/update_pairs.json and .png.
"""

from __future__ import annotations

import argparse
import copy
import gc
import json
import statistics
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json
from throughput import PlainDDPG, plain_inputs

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.training.policy import Updater

TASK = "FetchPush-v4"
VARIANTS = ("goalmap", "plain_torch_as_goalmap", "plain_code_on_goalmap_networks")


def pairs(batch_size: int, n: int) -> dict:
    """Seconds of each variant's updates over ``n`` rounds, and the ratios to plain PyTorch."""
    env = make_env(TASK, seed=0)
    batch = env.rollout(batch_size, break_when_any_done=False)
    batch["next", keys.REWARD] = -torch.ones(batch_size, 1)
    agent = make_agent(env)
    loss = GoalDDPGLoss(agent.actor, agent.critic)
    updater_recipe = load_recipe(None, [f"env.task={TASK}"])
    updater = Updater.from_sections(loss, updater_recipe.optim, updater_recipe.loss)
    dims = (
        batch[keys.OBSERVATION].shape[-1],
        batch[keys.GOAL].shape[-1],
        batch[keys.ACTION].shape[-1],
    )
    plain = PlainDDPG(*dims, fused=True, inplace_relu=True, one_adam=True, inplace_arith=True)
    on_ours = PlainDDPG(*dims, fused=True, inplace_relu=True, one_adam=True, inplace_arith=True)
    # the control runs on networks and an Adam goalmap builds, not on the very ones goalmap's
    # variant trains: each set of networks sees as many updates (see throughput.update_times)
    ours = make_agent(env)
    ours_updater = Updater.from_sections(
        GoalDDPGLoss(ours.actor, ours.critic), updater_recipe.optim, updater_recipe.loss
    )
    on_ours.actor, on_ours.critic = ours.actor.module.mlp, ours.critic.module.mlp
    # the targets: copies of goalmap's networks, as its loss's target parameters start
    on_ours.actor_t, on_ours.critic_t = copy.deepcopy(on_ours.actor), copy.deepcopy(on_ours.critic)
    on_ours.oa, on_ours.critic_params = ours_updater.optim, list(on_ours.critic.parameters())
    t = plain_inputs(batch)
    calls = {
        "goalmap": lambda: updater.update(batch),
        "plain_torch_as_goalmap": lambda: plain.update(*t),
        "plain_code_on_goalmap_networks": lambda: on_ours.update(*t),
    }
    for _ in range(20):  # warm-up
        for call in calls.values():
            call()
    times = {name: [] for name in VARIANTS}
    clock = time.perf_counter
    gc.collect()
    gc.disable()
    try:
        for i in range(n):
            for name in VARIANTS if i % 2 == 0 else VARIANTS[::-1]:
                t0 = clock()
                calls[name]()
                times[name].append(clock() - t0)
            if i % 40 == 39:
                updater.update_targets()
                plain.polyak()
                on_ours.polyak()
    finally:
        gc.enable()
    base = times["plain_torch_as_goalmap"]
    out = {
        "pairs": n,
        "ms": {
            name: {"min": min(v) * 1e3, "median": statistics.median(v) * 1e3}
            for name, v in times.items()
        },
    }
    for name in ("goalmap", "plain_code_on_goalmap_networks"):
        v = times[name]
        out[f"{name}_over_plain"] = {
            "paired_median": statistics.median(a / b for a, b in zip(v, base, strict=True)),
            "min_over_min": min(v) / min(base),
        }
    return out


def plot(result: dict, out_name: str = "update_pairs") -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    sizes = list(result["by_batch_size"])
    width = 0.12
    stats = ("paired_median", "min_over_min")
    for j, name in enumerate(("goalmap", "plain_code_on_goalmap_networks")):
        for k, stat in enumerate(stats):
            xs = [i + (j * len(stats) + k - 1.5) * width for i in range(len(sizes))]
            ys = [result["by_batch_size"][s][f"{name}_over_plain"][stat] for s in sizes]
            ax.bar(
                xs,
                ys,
                width,
                label=f"{name}: {stat.replace('_', ' ')}",
                color=f"C{j}",
                alpha=0.4 + 0.3 * k,
            )
    ax.axhline(1.0, color="k", lw=1)
    ax.set_xticks(range(len(sizes)), [f"batch {s}" for s in sizes])
    ax.set_ylabel("time over plain PyTorch with every goalmap choice")
    ax.set_ylim(0.9, 1.1)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{out_name}.png", dpi=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-sizes", default="8,256")
    parser.add_argument("--pairs", type=int, default=400)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--out-name",
        default="update_pairs",
        help="results/<name>.json and .png (another layout beside the default's)",
    )
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    by_size = {s: pairs(int(s), args.pairs) for s in args.batch_sizes.split(",")}
    path = write_json(
        f"{args.out_name}.json",
        {
            "command": "python benchmarks/update_pairs.py "
            + " ".join(sys.argv[1:] if argv is None else argv),
            "task": TASK,
            "torch_threads": args.threads,
            "by_batch_size": by_size,
        },
    )
    plot(json.loads(path.read_text()), args.out_name)
    for size, r in by_size.items():
        print(size, {k: v for k, v in r.items() if k.endswith("_over_plain")})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
