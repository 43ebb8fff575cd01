"""Would bfloat16 pay for the DDPG update on this CPU? The plain-PyTorch update of
``throughput.py`` timed in float32 and under ``torch.autocast("cpu", dtype=torch.bfloat16)``.

    python benchmarks/update_precision.py [--batch-sizes 256,1024] [--repeats 200]

A speed probe only: whether bf16 keeps learning intact is not measured here (nothing in
torchrl_goalmap uses bf16). Cycles of 40 updates + one target update, / 40, as the training loop
runs them; float32 and bf16 interleaved five times (median), on every core. The processor's bf16
instruction sets (``avx512_bf16``, ``amx_bf16``) are recorded beside the times: they decide the
ratio. Writes benchmarks/results/update_precision.json and update_precision.png.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json
from throughput import PlainDDPG, time_ms

OBS_DIM, GOAL_DIM, ACT_DIM = 25, 3, 4  # FetchPush-v4
CYCLE = 40


def bf16_flags() -> list[str]:
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        flags = []
    return sorted(f for f in flags if "bf16" in f)


def update_ms(batch_size: int, repeats: int) -> dict:
    g = torch.Generator().manual_seed(0)
    o, o2 = torch.randn(batch_size, OBS_DIM, generator=g), torch.randn(batch_size, OBS_DIM, generator=g)
    goal = torch.randn(batch_size, GOAL_DIM, generator=g)
    a = torch.rand(batch_size, ACT_DIM, generator=g) * 2 - 1
    r = -torch.ones(batch_size, 1)
    nets = {"float32": PlainDDPG(OBS_DIM, GOAL_DIM, ACT_DIM, foreach=True),
            "bf16_autocast": PlainDDPG(OBS_DIM, GOAL_DIM, ACT_DIM, foreach=True)}

    def cycle(name):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=name == "bf16_autocast"):
            for _ in range(CYCLE):
                nets[name].update(o, goal, a, r, o2, goal)
        nets[name].polyak()

    out = {name: [] for name in nets}
    for _ in range(5):
        for name in nets:
            out[name].append(time_ms(lambda n=name: cycle(n), max(1, repeats // CYCLE), warmup=1) / CYCLE)
    ms = {name: statistics.median(v) for name, v in out.items()}
    return {**ms, "ratio_bf16_to_float32": ms["bf16_autocast"] / ms["float32"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-sizes", default="256,1024")
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(os.cpu_count() or 1)
    sizes = [int(b) for b in args.batch_sizes.split(",")]
    by_batch = {str(b): update_ms(b, args.repeats) for b in sizes}
    path = write_json("update_precision.json", {
        "command": "python benchmarks/update_precision.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "cpu_bf16_flags": bf16_flags(), "measured_as": f"cycles of {CYCLE} updates + 1 target update, / {CYCLE}",
        "update_ms_by_batch_size": by_batch})
    fig, ax = plt.subplots(figsize=(6, 4))
    width = 0.38
    xs = range(len(sizes))
    for i, name in enumerate(("float32", "bf16_autocast")):
        ax.bar([x + (i - 0.5) * width for x in xs], [by_batch[str(b)][name] for b in sizes], width, label=name)
    ax.set_xticks(list(xs), [f"batch {b}" for b in sizes])
    ax.set_ylabel(f"one plain-PyTorch DDPG update, {torch.get_num_threads()} threads (ms)")
    ax.set_title(f"bf16 flags: {', '.join(bf16_flags()) or 'none'}", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "update_precision.png", dpi=120)
    print(f"wrote {path}")
    print(by_batch)
    return 0


if __name__ == "__main__":
    sys.exit(main())
