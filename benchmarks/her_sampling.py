"""One HER sample (batch 1024) against how full the buffer is: torchrl_goalmap's buffer as
training fills it, next to the stock ``torchrl.data.HERReplayBuffer`` relabelling.

    python benchmarks/her_sampling.py [--fills 5000,100000,1000000] [--repeats 200]

Three buffers of capacity 1M are filled with the same FetchPush-v4 transitions (one 5,000-step
rollout, repeated: 50-step episodes): the stock ``HERReplayBuffer`` (``stock_her``, which gathers
every key of each goal-source transition) and torchrl_goalmap's (``goalmap_all_keys``, the goal
sources' achieved goal read alone) with every key an env step yields, and torchrl_goalmap's with
the keys training stores (``goalmap``, the training path: ``her.stored_keys``, what the loss reads
and HER relabels). Interleaved five times (median), one thread, as a
sync learner samples between updates. Writes benchmarks/results/her_sampling.json and
her_sampling.png.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json
from throughput import time_ms
from torchrl.data import HERReplayBuffer, LazyTensorStorage

from torchrl_goalmap.data.her import make_her_buffer, stored_keys
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss

TASK = "FetchPush-v4"


def plot(result: dict, path) -> None:
    """her_sampling.png from a her_sampling.json result."""
    rows = result["by_fill"]
    samplers = [k for k in rows[0] if k not in ("fill", "ratio_to_stock")]
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in samplers:
        ax.plot([r["fill"] for r in rows], [r[name] for r in rows], "o-", label=name)
    ax.set_xscale("log")
    ax.set_xlabel("transitions stored")
    ax.set_ylabel(f"one HER sample, batch {result['batch_size']} (ms)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fills", default="5000,100000,1000000")
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    fills = [int(f) for f in args.fills.split(",")]
    torch.manual_seed(0)
    torch.set_num_threads(1)
    env = make_env(TASK, seed=0)
    chunk = env.rollout(5000, break_when_any_done=False).reshape(-1)
    agent = make_agent(env)
    full, kept = (make_her_buffer(max(fills), args.batch_size) for _ in range(2))
    stock = HERReplayBuffer(
        reward_fn=full.reward_fn,
        her_ratio=full.her_ratio,
        strategy=full.strategy,
        goal_key=full.goal_key,
        achieved_goal_key=full.achieved_goal_key,
        storage=LazyTensorStorage(max(fills)),
        batch_size=args.batch_size,
    )
    keep = stored_keys(chunk, GoalDDPGLoss(agent.actor, agent.critic).in_keys, kept)
    samplers = {
        "stock_her": stock.sample,
        "goalmap_all_keys": full.sample,
        "goalmap": kept.sample,
    }

    rows, stored = [], 0
    for fill in fills:
        while stored < fill:
            part = chunk[: fill - stored]
            full.extend(part)
            stock.extend(part)
            kept.extend(part.select(*keep))
            stored = len(full)
        runs = {name: [] for name in samplers}
        for _ in range(5):
            for name, fn in samplers.items():
                runs[name].append(time_ms(fn, args.repeats // 5))
        row = {"fill": stored, **{k: statistics.median(v) for k, v in runs.items()}}
        row["ratio_to_stock"] = row["goalmap"] / row["stock_her"]
        rows.append(row)
        print(row, flush=True)
    path = write_json(
        "her_sampling.json",
        {
            "command": "python benchmarks/her_sampling.py "
            + " ".join(sys.argv[1:] if argv is None else argv),
            "task": TASK,
            "batch_size": args.batch_size,
            "torch_threads": 1,
            "keys_all": len(list(chunk.keys(True, True))),
            "keys_stored": len(keep),
            "unit": "ms per sample()",
            "by_fill": rows,
        },
    )
    plot(json.loads(path.read_text()), RESULTS / "her_sampling.png")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
