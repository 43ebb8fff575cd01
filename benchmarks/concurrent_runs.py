"""N trainings at once against the same N one after the other, with the library's thread share
and with every run on all the cores (what torch gives each process by itself).

    python benchmarks/concurrent_runs.py --counts 1 2 4 --frames 3000

Each run is ``goalmap train-policy recipes/fetch_reach.yaml`` training a policy for ``--frames``
env steps in its own process, as a user running seeds side by side would start them. ``shared``:
the library's default (``collector.learner_threads=0``, no ``OMP_NUM_THREADS``): each run takes
an equal share of the cores among the live runs. ``all_cores``: ``collector.learner_threads``
set to the machine's cores in every run. A count's figure is the wall seconds from the first
start to the last end: N started together, against N started one after another (the sum).
Writes results/concurrent_runs.json and .png.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import RESULTS, write_json

RECIPE = Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml"
MODES = ("shared", "all_cores")


def command(frames: int, out: Path, mode: str, seed: int) -> list[str]:
    threads = os.cpu_count() if mode == "all_cores" else 0
    return [
        sys.executable,
        "-m",
        "torchrl_goalmap",
        "train-policy",
        str(RECIPE),
        "--out",
        str(out),
        f"seed={seed}",
        "policy.source=train",
        f"collector.total_frames={frames}",
        f"evaluation.every_frames={frames}",
        "evaluation.train_episodes=10",
        "evaluation.goal_pairs_episodes=0",
        "logger.backend=none",
        f"collector.learner_threads={threads}",
    ]


def launch(n: int, frames: int, mode: str, root: Path, together: bool) -> dict:
    """Runs ``n`` trainings, together or one after another; wall seconds and each run's
    training-loop seconds (its ``train_policy`` stage's ``wall_time_s``)."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["TQDM_DISABLE"] = "1"
    cmds = [command(frames, root / f"{mode}-{n}-{together}-{i}", mode, i) for i in range(n)]
    t0 = time.perf_counter()
    outputs = []
    if together:
        procs = [
            subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for c in cmds
        ]
        outputs = [p.communicate() for p in procs]
        codes = [p.returncode for p in procs]
    else:
        codes = []
        for c in cmds:
            done = subprocess.run(c, env=env, capture_output=True, text=True)
            outputs.append((done.stdout, done.stderr))
            codes.append(done.returncode)
    wall = time.perf_counter() - t0
    if any(codes):
        raise SystemExit(f"a run failed: {outputs[codes.index(next(c for c in codes if c))][1]}")
    loops = []
    for stdout, _ in outputs:
        line = next(ln for ln in stdout.splitlines() if ln.startswith('{"train_policy"'))
        loops.append(json.loads(line)["train_policy"]["wall_time_s"])
    threads = sorted({ln for _, err in outputs for ln in err.splitlines() if "learner on" in ln})
    return {"wall_s": round(wall, 1), "train_loop_s": [round(x, 1) for x in loops], "said": threads}


def plot(result: dict, path) -> None:
    counts = [r["runs"] for r in result["counts"]]
    fig, ax = plt.subplots(figsize=(7, 4))
    width = 0.2
    for j, (mode, how) in enumerate(
        [("shared", "together"), ("shared", "one_after_another"), ("all_cores", "together")]
    ):
        xs, ys = [], []
        for i, r in enumerate(result["counts"]):
            if how in r.get(mode, {}):
                xs.append(i + (j - 1) * width)
                ys.append(r[mode][how]["wall_s"])
        ax.bar(xs, ys, width, label=f"{mode}, {how.replace('_', ' ')}")
    ax.set_xticks(range(len(counts)), [f"{n} run(s)" for n in counts])
    ax.set_ylabel("wall seconds, first start to last end")
    ax.set_title(
        f"FetchReach trainings of {result['frames']} env steps ({result['cpu']})", fontsize=9
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument(
        "--all-cores-counts",
        type=int,
        nargs="*",
        default=[1, 2],
        help="counts also run with every run on all the cores (slow when several: that is "
        "what is measured)",
    )
    args = parser.parse_args(argv)
    from torchrl_goalmap.record import cpu_model

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.counts:
            row = {"runs": n, "shared": {}}
            row["shared"]["together"] = launch(n, args.frames, "shared", Path(tmp), True)
            if n > 1:
                row["shared"]["one_after_another"] = launch(
                    n, args.frames, "shared", Path(tmp), False
                )
            else:
                row["shared"]["one_after_another"] = row["shared"]["together"]
            if n in args.all_cores_counts:
                row["all_cores"] = {
                    "together": launch(n, args.frames, "all_cores", Path(tmp), True)
                }
            s = row["shared"]
            row["together_over_one_after_another"] = round(
                s["together"]["wall_s"] / s["one_after_another"]["wall_s"], 3
            )
            if "all_cores" in row:
                row["all_cores_together_over_shared_together"] = round(
                    row["all_cores"]["together"]["wall_s"] / s["together"]["wall_s"], 3
                )
            rows.append(row)
            print(json.dumps(row), flush=True)
    result = {
        "command": "python benchmarks/concurrent_runs.py " + " ".join(sys.argv[1:]),
        "frames": args.frames,
        "cpu": cpu_model(),
        "counts": rows,
    }
    path = write_json("concurrent_runs.json", result)
    plot(json.loads(path.read_text()), RESULTS / "concurrent_runs.png")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
