"""Does bfloat16 pay for the DDPG update on this CPU? One update timed in float32 and in bfloat16,
both as plain PyTorch (the ``throughput.py`` reference) and as torchrl_goalmap's own update
(``optim.precision``, ``torchrl_goalmap/precision.py``).

    python benchmarks/update_precision.py [--batch-sizes 256,1024] [--repeats 200]

A speed probe only: whether bfloat16 keeps learning intact is measured by training runs (README).
Plain PyTorch runs the whole update under ``torch.autocast("cpu", dtype=torch.bfloat16)``;
torchrl_goalmap runs only the hidden layers so (output layers, losses, optimiser in float32), on
a batch of FetchPush-v4 transitions. Cycles of 40 updates + one target update, / 40, as the
training loop runs them; the four interleaved five times (median), on every core. The processor's
bfloat16 instruction sets (``avx512_bf16``, ``amx_bf16``) are recorded beside the times: they
decide the ratio. Writes benchmarks/results/update_precision.json and update_precision.png.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_json
from throughput import PlainDDPG, plain_inputs, time_ms

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.modules.precision import cpu_bf16_flags
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.training.policy import Updater

TASK = "FetchPush-v4"
CYCLE = 40
NAMES = ("plain_float32", "plain_bf16_autocast", "goalmap_float32", "goalmap_bfloat16")


def update_ms(batch_size: int, repeats: int) -> dict:
    env = make_env(TASK, seed=0)
    batch = env.rollout(batch_size, break_when_any_done=False)
    env.close()
    batch["next", keys.REWARD] = -torch.ones(batch_size, 1)
    t = plain_inputs(batch)
    obs_dim, goal_dim, act_dim = (x.shape[-1] for x in t[:3])
    plain = {
        "plain_float32": PlainDDPG(obs_dim, goal_dim, act_dim, foreach=True),
        "plain_bf16_autocast": PlainDDPG(obs_dim, goal_dim, act_dim, foreach=True),
    }
    cfg = load_recipe(None, [f"env.task={TASK}"])
    updaters = {}
    for name, dtype in (("goalmap_float32", None), ("goalmap_bfloat16", torch.bfloat16)):
        agent = make_agent(make_env(TASK, seed=0))
        agent.normalizer.update(t[0], t[1])
        updaters[name] = Updater.from_sections(
            GoalDDPGLoss(agent.actor, agent.critic, hidden_dtype=dtype), cfg.optim, cfg.loss
        )

    def cycle(name):
        if name in updaters:
            for _ in range(CYCLE):
                updaters[name].update(batch)
            updaters[name].update_targets()
            return
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=name == "plain_bf16_autocast"):
            for _ in range(CYCLE):
                plain[name].update(*t)
        plain[name].polyak()

    out = {name: [] for name in NAMES}
    for _ in range(5):
        for name in NAMES:
            out[name].append(
                time_ms(lambda n=name: cycle(n), max(1, repeats // CYCLE), warmup=1) / CYCLE
            )
    ms = {name: statistics.median(v) for name, v in out.items()}
    return {
        **ms,
        "ratio_plain": ms["plain_bf16_autocast"] / ms["plain_float32"],
        "ratio_goalmap": ms["goalmap_bfloat16"] / ms["goalmap_float32"],
    }


def plot(result: dict, path) -> None:
    """update_precision.png from an update_precision.json result."""
    by_batch = result["update_ms_by_batch_size"]
    sizes = list(by_batch)
    names = [n for n in NAMES if n in next(iter(by_batch.values()))]
    fig, ax = plt.subplots(figsize=(6, 4))
    width = 0.8 / max(len(names), 1)
    xs = range(len(sizes))
    for i, name in enumerate(names):
        ax.bar(
            [x + (i - (len(names) - 1) / 2) * width for x in xs],
            [by_batch[b][name] for b in sizes],
            width,
            label=name,
        )
    ax.set_xticks(list(xs), [f"batch {b}" for b in sizes])
    threads = result.get("torch_threads", result["machine"].get("torch_threads"))
    ax.set_ylabel(f"one DDPG update, {threads} threads (ms)")
    ax.set_title(f"bf16 flags: {', '.join(result['cpu_bf16_flags']) or 'none'}", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-sizes", default="256,1024")
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(os.cpu_count() or 1)
    sizes = [int(b) for b in args.batch_sizes.split(",")]
    by_batch = {str(b): update_ms(b, args.repeats) for b in sizes}
    path = write_json(
        "update_precision.json",
        {
            "command": "python benchmarks/update_precision.py "
            + " ".join(sys.argv[1:] if argv is None else argv),
            "cpu_bf16_flags": list(cpu_bf16_flags()),
            "task": TASK,
            "measured_as": f"cycles of {CYCLE} updates + 1 target update, / {CYCLE}",
            "update_ms_by_batch_size": by_batch,
            "torch_threads": torch.get_num_threads(),
        },
    )
    plot(json.loads(path.read_text()), RESULTS / "update_precision.png")
    print(f"wrote {path}")
    print(by_batch)
    return 0


if __name__ == "__main__":
    sys.exit(main())
