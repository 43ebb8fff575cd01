"""``goalmap adapt``'s wall time with and without its leave-one-out estimate, for several
source trees of this library side by side in one run.

    python benchmarks/adapt_speed.py --tree before=/path/to/checkout --tree after=. \
        [--recipe recipes/fetch_push.yaml] [--demos fetch_push_codes_train.jsonl] [--rounds 3]
    python benchmarks/adapt_speed.py --tree minibatch=. \
        --tree full=.@distance.batch_size=0,distance.steps=1000   # one tree, two settings

Each run is a fresh process that imports the package from its tree and calls its ``adapt`` on
``--demos`` (8 numeric instructions: a set whose leave-one-out is estimated) and the zoo's
policy, with no evaluation lines (so no
episode runs): the head fit alone (``--no-leave-one-out``), or the fit and the leave-one-out
estimate (one more head per demonstration). Figures per tree: the whole call's wall seconds
and the head fit's (the summary's ``adapt_wall_time_s``), medians over rounds, and the
leave-one-out's own figure (median and worst goal error, first round) that interleave
the trees (every other round in reverse order). Writes benchmarks/results/adapt_speed.json and
its PNG.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import RESULTS, commit, write_json

_RUN = """
import json, sys, tempfile, time
from pathlib import Path
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.workflows.adapt import adapt
if __name__ == "__main__":
    recipe_path, demos, loo = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
    recipe = load_recipe(recipe_path, sys.argv[4:])
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        s = adapt(recipe, demos, None, Path(out), leave_out=loo)
        wall = time.perf_counter() - start
    error = (s.get("leave_one_out") or {}).get("goal_error_m") or {}
    print(json.dumps({"wall_s": wall, "head_fit_s": s["adapt_wall_time_s"],
                      "demonstrations": s["demonstrations"],
                      "loo_median_mm": 1000 * error["median"] if error else None,
                      "loo_max_mm": 1000 * error["max"] if error else None}))
"""

MODES = {"head_fit": "0", "with_leave_one_out": "1"}


def run_once(tree: Path, recipe: str, demos: str, loo: str, overrides=()) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "TQDM_DISABLE": "1"}
    with tempfile.TemporaryDirectory() as cwd:
        out = subprocess.run(
            [sys.executable, "-c", _RUN, str(tree / recipe), demos, loo, *overrides],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
    if out.returncode != 0:
        raise SystemExit(f"adapt_speed: {tree}: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def plot(result: dict, path) -> None:
    """adapt_speed.png: each tree's wall seconds, head fit alone and with leave-one-out."""
    trees = list(result["trees"])
    fig, ax = plt.subplots(figsize=(6, 4))
    width = 0.8 / len(MODES)
    for i, mode in enumerate(MODES):
        ax.bar(
            [t + i * width for t in range(len(trees))],
            [result["trees"][name][mode]["wall_s"] for name in trees],
            width,
            label=mode.replace("_", " "),
        )
    ax.set_xticks([t + width / 2 for t in range(len(trees))], trees)
    ax.set_ylabel("goalmap adapt, wall seconds")
    ax.set_title(f"{result['task']}, {result['demonstrations']} demonstrations")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--tree",
        action="append",
        required=True,
        metavar="NAME=PATH[@key=value,...]",
        help="a source tree, and recipe overrides for its runs after an @",
    )
    parser.add_argument("--recipe", default="recipes/fetch_push.yaml")
    parser.add_argument("--demos", default="fetch_push_codes_train.jsonl")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out-name", default="adapt_speed")
    args = parser.parse_args(argv)
    specs = dict(t.split("=", 1) for t in args.tree)
    trees = {name: spec.split("@", 1)[0] for name, spec in specs.items()}
    overrides = {
        name: [o for o in spec.split("@", 1)[1].split(",") if o] if "@" in spec else []
        for name, spec in specs.items()
    }
    runs = {name: {mode: [] for mode in MODES} for name in trees}
    for r in range(args.rounds):
        order = list(trees) if r % 2 == 0 else list(trees)[::-1]
        for name in order:
            for mode, flag in MODES.items():
                runs[name][mode].append(
                    run_once(
                        Path(trees[name]).resolve(), args.recipe, args.demos, flag, overrides[name]
                    )
                )
                print(name, mode, runs[name][mode][-1], flush=True)
    first = next(iter(runs.values()))["head_fit"][0]
    result = {
        "command": "python benchmarks/adapt_speed.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "recipe": args.recipe,
        "demos": args.demos,
        "task": Path(args.recipe).stem,
        "demonstrations": first["demonstrations"],
        "rounds": args.rounds,
        "trees": {
            name: {
                "commit": commit(Path(trees[name])),
                "overrides": overrides[name],
                **{
                    mode: {
                        "wall_s": statistics.median(x["wall_s"] for x in rs),
                        "head_fit_s": statistics.median(x["head_fit_s"] for x in rs),
                        # the estimate itself, so that a faster leave-one-out shows what it says
                        "loo_median_mm": rs[0]["loo_median_mm"],
                        "loo_max_mm": rs[0]["loo_max_mm"],
                    }
                    for mode, rs in modes.items()
                },
            }
            for name, modes in runs.items()
        },
    }
    for t in result["trees"].values():
        t["leave_one_out_over_head_fit"] = round(
            t["with_leave_one_out"]["wall_s"] / t["head_fit"]["wall_s"], 3
        )
    path = write_json(f"{args.out_name}.json", result)
    plot(json.loads(path.read_text()), RESULTS / f"{args.out_name}.png")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
