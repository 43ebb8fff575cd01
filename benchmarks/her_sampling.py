"""One HER sample (batch 1024) against how full the buffer is: torchrl_goalmap's buffer next to
the stock ``torchrl.data.HERReplayBuffer`` relabelling, on the same storage.

    python benchmarks/her_sampling.py [--fills 5000,100000,1000000] [--repeats 200]

The storage is filled with FetchPush-v4 transitions (one 5,000-step rollout, repeated: 50-step
episodes), the training loop's keys and capacity 1M. At each fill both relabellings sample
from the same buffer, interleaved five times (median); the stock one is ``HERReplayBuffer._sample``
called on it, which gathers every key of each goal-source transition, where torchrl_goalmap reads
their achieved goal alone. One thread, as a sync learner's sampling runs between updates.
Writes benchmarks/results/her_sampling.json and her_sampling.png.
"""
from __future__ import annotations

import argparse
import statistics
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json
from throughput import time_ms
from torchrl.data import HERReplayBuffer

from torchrl_goalmap.envs import make_env
from torchrl_goalmap.her import make_her_buffer

TASK = "FetchPush-v4"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fills", default="5000,100000,1000000")
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    fills = [int(f) for f in args.fills.split(",")]
    torch.manual_seed(0)
    torch.set_num_threads(1)
    chunk = make_env(TASK, seed=0).rollout(5000, break_when_any_done=False).reshape(-1)
    rb = make_her_buffer(max(fills), args.batch_size)

    def goalmap():
        rb.sample()

    def stock():
        HERReplayBuffer._sample(rb, args.batch_size)

    rows, stored = [], 0
    for fill in fills:
        while stored < fill:
            rb.extend(chunk[: fill - stored])
            stored = len(rb)
        runs = {"goalmap": [], "stock_her": []}
        for _ in range(5):
            runs["goalmap"].append(time_ms(goalmap, args.repeats // 5))
            runs["stock_her"].append(time_ms(stock, args.repeats // 5))
        row = {"fill": stored, **{k: statistics.median(v) for k, v in runs.items()}}
        row["ratio"] = row["goalmap"] / row["stock_her"]
        rows.append(row)
        print(row, flush=True)
    path = write_json("her_sampling.json", {
        "command": "python benchmarks/her_sampling.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "task": TASK, "batch_size": args.batch_size, "torch_threads": 1,
        "unit": "ms per sample()", "by_fill": rows})
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in ("stock_her", "goalmap"):
        ax.plot([r["fill"] for r in rows], [r[name] for r in rows], "o-", label=name)
    ax.set_xscale("log")
    ax.set_xlabel("transitions stored")
    ax.set_ylabel(f"one HER sample, batch {args.batch_size} (ms)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "her_sampling.png", dpi=120)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
