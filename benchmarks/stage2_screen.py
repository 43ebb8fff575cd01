"""Stage 2's levers screened: one recipe variant per lever, trained on one task, each a
checkpointed ``goalmap train-policy`` run that resumes after any stop.

    python benchmarks/stage2_screen.py --task FetchPush-v4 --frames 150000 --variants recipe upd80
    python benchmarks/stage2_screen.py --task FetchPush-v4 --frames 150000 --summarise

A variant is a name from :data:`VARIANTS` (a list of recipe overrides on the task's recipe) or
``NAME=key=value,key=value``. Runs live in ``--runs-dir/TASK/NAME-sSEED``; a run with a
``policy.pt`` is done and is not trained again, one with a checkpoint resumes. After each run the
results file (``--out``, default ``stage2_screen.json``) is rewritten from every run directory
of the task: each variant's curve (env steps, training wall seconds, success), the env steps and
wall seconds at which it first reaches ``--target``, and its best success. Wall seconds are
those of a run that may have shared the machine: compare them only between runs of one campaign.

A run the file recorded whose directory is gone (another machine's, or a lost one) stays as
recorded, so the seeds of one variant may come from several campaigns; each run says its commit
and processor. ``variants`` gives each variant's median over its seeds at the env steps every
seed reached, and where that median first reaches the target: a lever changes a recipe on
three seeds' median, not on one seed's curve.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from _common import RESULTS, speed_at_start, write_result
from policy_learning import TARGETS, TASK_RECIPES, evals_of, settings_of
from policy_learning import summarise as summarise_seeds

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.errors import CheckpointError
from torchrl_goalmap.record import commit, cpu_model
from torchrl_goalmap.run_files import CHECKPOINT_DIR, POLICY_FILE
from torchrl_goalmap.training.checkpointer import RunCheckpoint

# Each lever alone, against the task's recipe (``recipe``).
VARIANTS: dict[str, list[str]] = {
    "recipe": [],
    # replay ratio: twice the updates per collected step, or a quarter of the batch
    "upd80": ["optim.updates_per_batch=80"],
    "b256_u80": ["buffer.batch_size=256", "optim.updates_per_batch=80"],
    # less exploration noise (the HER paper's 0.2 / 0.3 were tuned with 19 workers)
    "noise_low": ["exploration.noise_std=0.1", "exploration.random_eps=0.1"],
    "her_ratio_0.5": ["buffer.her_ratio=0.5"],
    # the noise falls to a quarter over the first 100,000 env steps
    "noise_decay": ["exploration.decay_frames=100000", "exploration.final_scale=0.25"],
    # the targets' pace per env step: one soft update per cycle, and Push's cycle is 200 env
    # steps, twice OpenAI baselines' HER on one CPU (2 rollouts of 50 a cycle), so 0.1 a cycle
    # moves them as 0.05 per 100 steps does
    "tau_0.1": ["loss.tau=0.1"],
    "nstep3_tau_0.1": ["loss.n_step=3", "loss.tau=0.1"],
    "nstep2": ["loss.n_step=2"],
    "nstep3": ["loss.n_step=3"],
    "nstep5": ["loss.n_step=5"],  # the Reach and PointMaze recipes' returns
    # half of each batch from episodes by how far their goal moved (most of Push's early
    # episodes never touch the block)
    "motion50": ["buffer.motion_share=0.5"],
    "nstep3_motion50": ["loss.n_step=3", "buffer.motion_share=0.5"],
    # and the noise falling to a quarter over 150,000 env steps: past take-off, the data of a
    # policy that pushes well, not of its 30 % random actions
    "nstep3_motion50_decay150": [
        "loss.n_step=3",
        "buffer.motion_share=0.5",
        "exploration.decay_frames=150000",
        "exploration.final_scale=0.25",
    ],
    # and the targets twice as fast (tau_0.1's pace)
    "nstep3_motion50_tau0.1": ["loss.n_step=3", "buffer.motion_share=0.5", "loss.tau=0.1"],
    # every draw by motion: no uniform share left for the episodes where nothing moved
    "nstep3_motion100": ["loss.n_step=3", "buffer.motion_share=1.0"],
    # a LayerNorm after each hidden layer of the critic
    "ddpg_layernorm": ["policy.critic_norm=layer"],
    # TorchRL's other losses, at their own defaults
    "td3": ["loss.kind=td3"],
    "sac": ["loss.kind=sac"],
    "tqc": ["loss.kind=tqc"],
    "crossq": ["loss.kind=crossq", "policy.critic_norm=batch"],
    "redq": ["loss.kind=redq"],
    # TD3 with the levers DDPG's Push recipe won with
    "td3_nstep3_motion50": ["loss.kind=td3", "loss.n_step=3", "buffer.motion_share=0.5"],
}

# Each training segment's commit and processor, in the run directory (a run may resume on
# another tree or machine than the one that started it).
MADE_BY = "made_by.json"

# What a screen run does not need: the end-of-run goal pairs, frequent checkpoints.
RUN_OVERRIDES = ["policy.source=train", "evaluation.goal_pairs_episodes=0"]


def parse_variant(spec: str) -> tuple[str, list[str]]:
    if "=" not in spec:
        if spec not in VARIANTS:
            raise SystemExit(
                f"stage2_screen: variant {spec!r} is not one of {sorted(VARIANTS)}; or write "
                f"NAME=key=value,key=value"
            )
        return spec, VARIANTS[spec]
    name, overrides = spec.split("=", 1)
    return name, [o for o in overrides.split(",") if o]


def run_one(task: str, name: str, overrides: list[str], seed: int, args) -> Path:
    """Trains (or resumes) one variant's run; returns its directory."""
    run_dir = Path(args.runs_dir) / task / f"{name}-s{seed}"
    if (run_dir / POLICY_FILE).exists():
        return run_dir
    cmd = [
        sys.executable,
        "-m",
        "torchrl_goalmap",
        "train-policy",
        str(TASK_RECIPES[task]),
        "--out",
        str(run_dir),
        *(["--resume"] if (run_dir / CHECKPOINT_DIR).exists() else []),
        f"seed={seed}",
        f"collector.total_frames={args.frames}",
        # an evaluation at every checkpoint, the last one included: the checkpoint holds the curve
        f"evaluation.every_frames={args.eval_every}",
        f"checkpoint.every_frames={args.eval_every}",
        *RUN_OVERRIDES,
        *overrides,
    ]
    print(" ".join(cmd), flush=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / MADE_BY).write_text(json.dumps([*segments_of(run_dir), this_tree()]))
    subprocess.run(cmd, check=True, env={**os.environ, "TQDM_DISABLE": "1"})
    return run_dir


def read_run(run_dir: Path) -> dict | None:
    """A run directory's evaluations and settings (``None`` before its first checkpoint), with
    the commits and processors that trained it (those of the tree reading it for a run that
    did not record them)."""
    state = RunCheckpoint(run_dir, "train").progress()
    if state is None:
        return None
    recipe = load_recipe(run_dir / "recipe.yaml")
    name, seed = run_dir.name.rsplit("-s", 1)
    return {
        "variant": name,
        "seed": int(seed),
        "source": str(run_dir),
        "done": (run_dir / POLICY_FILE).exists(),
        "eval_episodes": recipe.evaluation.train_episodes,
        "settings": settings_of(recipe),
        **made_by(run_dir),
        **evals_of(state["evals"]),
    }


def this_tree() -> dict:
    return {"commit": commit(), "cpu": cpu_model()}


def segments_of(run_dir: Path) -> list[dict]:
    """The training segments a run directory recorded ([] for one that recorded none)."""
    record = run_dir / MADE_BY
    return json.loads(record.read_text()) if record.exists() else []


def made_by(run_dir: Path) -> dict:
    segments = segments_of(run_dir) or [this_tree()]
    return {
        key: " + ".join(dict.fromkeys(str(s[key]) for s in segments)) for key in ("commit", "cpu")
    }


def read_or_keep(run_dir: Path, recorded: list[dict]) -> dict | None:
    """:func:`read_run`, or, for a run whose checkpoint an earlier library version wrote, its
    entry as the results file last recorded it."""
    try:
        return read_run(run_dir)
    except CheckpointError:
        return next((r for r in recorded if Path(r["source"]).resolve() == run_dir.resolve()), None)


def gathered_runs(task_dir: Path, recorded: list[dict], file_provenance: dict) -> list[dict]:
    """The runs of ``task_dir``, then every recorded run whose directory is gone (those
    recorded before runs carried a commit and processor take the file's)."""
    runs = [
        r for d in sorted(task_dir.glob("*-s*")) if (r := read_or_keep(d, recorded)) is not None
    ]
    read = {(r["variant"], r["seed"]) for r in runs}
    for r in recorded:
        if Path(r["source"]).exists():
            continue
        if (r["variant"], r["seed"]) in read:
            raise SystemExit(
                f"stage2_screen: {r['variant']}-s{r['seed']} is both in {task_dir} and recorded "
                f"from {r['source']}, which is gone; rename one run directory or use another --out"
            )
        runs.append({**file_provenance, **r})
    return sorted(runs, key=lambda r: (r["variant"], r["seed"]))


def first_at(evals: list[dict], target: float) -> dict | None:
    """The first evaluation at ``target`` or above (success rates are float32: a tolerance)."""
    return next((e for e in evals if e["success_rate"] >= target - 1e-6), None)


def summarise(runs: list[dict], target: float) -> dict:
    out = {}
    for r in runs:
        hit = first_at(r["evals"], target)
        best = max(r["evals"], key=lambda e: e["success_rate"]) if r["evals"] else None
        last = r["evals"][-1] if r["evals"] else None
        out[f"{r['variant']}-s{r['seed']}"] = {
            "env_steps_to_target": hit and hit["env_steps"],
            "wall_s_to_target": hit and round(hit["wall_s"], 1),
            "best_success": best and best["success_rate"],
            "best_at_env_steps": best and best["env_steps"],
            "last_env_steps": last and last["env_steps"],
            "last_success": last and last["success_rate"],
            "env_steps_per_s": last and round(last["env_steps"] / max(last["wall_s"], 1e-9), 1),
            "done": r["done"],
        }
    return out


def summarise_variants(runs: list[dict], target: float) -> dict:
    """Each variant's median over its seeds (:func:`policy_learning.summarise`), at the env
    steps every seed reached."""
    by_variant: dict[str, list[dict]] = {}
    for r in runs:
        if r["evals"]:
            by_variant.setdefault(r["variant"], []).append(r)
    return {name: summarise_seeds(seeds, target) for name, seeds in sorted(by_variant.items())}


def plot(result: dict, path) -> None:
    """Each variant's success against env steps, a panel per task, the target dashed: one
    seed's curve as it is; several seeds' median bold, the seeds thin in its colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = result["tasks"]
    fig, axes = plt.subplots(1, len(tasks), figsize=(7 * len(tasks), 4.2), squeeze=False)
    for ax, (task, t) in zip(axes[0], tasks.items(), strict=True):
        by_variant: dict[str, list[dict]] = {}
        for r in t["runs"]:
            by_variant.setdefault(r["variant"], []).append(r)
        for i, (name, seeds) in enumerate(by_variant.items()):
            color = f"C{i % 10}"
            for r in seeds:
                xs = [e["env_steps"] for e in r["evals"]]
                ys = [e["success_rate"] for e in r["evals"]]
                if len(seeds) == 1:
                    ax.plot(xs, ys, marker=".", color=color, label=f"{name} (seed {r['seed']})")
                else:
                    ax.plot(xs, ys, color=color, lw=0.6, alpha=0.35)
            if len(seeds) > 1:
                median = t["variants"][name]["median_success"]
                ax.plot(
                    [int(x) for x in median],
                    list(median.values()),
                    color=color,
                    lw=2,
                    label=f"{name} (median of {len(seeds)} seeds)",
                )
        ax.axhline(t["target"], color="grey", lw=0.8, ls="--")
        ax.set_xlabel("env steps")
        episodes = sorted({r["eval_episodes"] for r in t["runs"]})
        ax.set_ylabel(f"deterministic success ({'/'.join(map(str, episodes))} episodes)")
        ax.set_title(f"{task}: stage-2 levers", fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="FetchPush-v4", choices=sorted(TASK_RECIPES))
    parser.add_argument("--frames", type=int, default=150_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--variants", nargs="*", default=[])
    parser.add_argument("--runs-dir", default="runs/screen")
    parser.add_argument(
        "--eval-every", type=int, default=10_000, help="evaluation and checkpoint period"
    )
    parser.add_argument("--target", type=float, default=None)
    parser.add_argument("--out", default="stage2_screen.json")
    parser.add_argument(
        "--summarise", action="store_true", help="only rewrite the results from the run dirs"
    )
    args = parser.parse_args(argv)
    target = args.target if args.target is not None else TARGETS.get(args.task, 0.9)
    command = "python benchmarks/stage2_screen.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )

    def write() -> Path:
        task_dir = Path(args.runs_dir) / args.task
        path = Path(args.out)
        path = path if path.is_absolute() or path.parent != Path(".") else RESULTS / path
        old = json.loads(path.read_text()) if path.exists() else {}
        tasks = old.get("tasks", {})
        recorded = tasks.get(args.task, {}).get("runs", [])
        file_provenance = {
            "commit": old.get("commit"),
            "cpu": old.get("machine", {}).get("cpu_model"),
        }
        runs = gathered_runs(task_dir, recorded, file_provenance)
        tasks[args.task] = {
            "target": target,
            "frames": args.frames,
            "runs": runs,
            "summary": summarise(runs, target),
            "variants": summarise_variants(runs, target),
        }
        commands = [c for c in old.get("commands", []) if c != command] + [command]
        return write_result(
            path,
            {
                "raw_steps_per_s": speed_at_start(),
                "command": command,
                "commands": commands,
                "tasks": tasks,
            },
        )

    if not args.summarise:
        for spec in args.variants:
            name, overrides = parse_variant(spec)
            for seed in args.seeds:
                run_one(args.task, name, overrides, seed, args)
                write()
    path = write()
    plot(json.loads(path.read_text()), path.with_suffix(".png"))
    print(f"wrote {path}")
    print(json.dumps(json.loads(path.read_text())["tasks"][args.task]["summary"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
