"""Stage 1 on instruction sets drawn at random, not designed: does a new set of a few
demonstrations carry over to its unseen instructions?

    python benchmarks/instruction_sets.py --tasks FetchReach-v4 FetchPush-v4 --ks 8

For each task, family, k and seed a set is drawn (``_instruction_sets.py``): ``affine`` and
``smooth`` continuous codes (a random affine or tanh-network map of the goal, code dimension
drawn from 3 to 12, random scales and offsets) with k demonstrations uniform in the goal box and
``--test`` unseen codes; ``symbolic``: k symbols at random places, a third of the coordinates on
the box's edges, each demonstrated once with ``--noise`` metres of noise and tested at its true
place; ``english``: k places of the task's 3-level grid, one phrasing each, tested in sentence
patterns, words and word orders that neither the library's sentence generator nor the
spatial-language prior's data use, beside out-of-domain sentences that must be refused. The zoo policy and its stored (g, g′) pairs are reused; only the distance head is trained
on the k demonstrations (as ``goalmap adapt`` does), with the recipe's stage-1 settings and any
``--variant`` overrides. Every test instruction is followed for one episode by the pipeline and,
given g*, by the oracle (the same policy), in the same env states.

Reported per task, family, variant and k: the median and the worst pipeline/oracle ratio over
seeds, the planned goal's error ‖ĝ − g*‖, the shares of valid and of out-of-domain instructions
refused, and the adapt seconds. The draws use seeds from 10,000 up: no choice in the library or its recipes was
made on them (development used the draws of ``adapt_instructions.py``, seeds below 10,000).
``--curvature`` bends the smooth maps more or less on the same draws (``smooth-cX`` rows, and a
plot of the ratios against it), so how the head degrades from affine to non-linear is a curve.
Resumable; writes benchmarks/results/instruction_sets.json and .png.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS
from _experiments import Results, recipe_for
from _instruction_sets import SMOOTH_CURVATURE, SPLITS, CodeMap, EnglishPlaces, SymbolicPlaces
from tensordict.nn import TensorDictModule, TensorDictSequential

from torchrl_goalmap import keys
from torchrl_goalmap.assets import zoo_goal_pairs_path, zoo_path
from torchrl_goalmap.collectors.episodes import run_episodes
from torchrl_goalmap.envs import goal_box, make_env
from torchrl_goalmap.modules.agent import load_policy
from torchrl_goalmap.modules.distance_head import ridge_fit
from torchrl_goalmap.modules.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.adapt import leave_one_out
from torchrl_goalmap.workflows.common import (
    calibrated_threshold,
    fit_distance_head,
    plan_instructions,
    recipe_planner,
)
from torchrl_goalmap.workflows.train import load_instructions

SEED_BASE = 10_000
SUCCESS_RADIUS_M = 0.05
FAMILIES = ("affine", "smooth", "symbolic", "english")
# Stage-1 variants compared on the same draws: the library's defaults, and the paper's head
# (a plain MLP s(c) trained on Eq. 2 alone).
VARIANTS = {
    "default": [],
    # the library's head with r(g)'s correction kept whole (no pairs held out to calibrate it)
    "uncalibrated": ["distance.calibration_pairs=0"],
    # the head fitted by minibatches of 512 tuples, which need more steps than the exact gradient
    "minibatch": ["distance.batch_size=512", "distance.steps=3000"],
    # the exact gradient as the defaults give it, named so that a comparison with minibatch
    # written under this name reruns from its recorded command
    "full_batch": ["distance.batch_size=0", "distance.steps=1000"],
    "paper": [
        "distance.instruction_path=mlp",
        "distance.anchor_weight=0",
        "distance.calibration_pairs=0",
    ],
}


def draw_seed(family: str, seed: int) -> int:
    """The generator seed of a family's ``seed``-th draw."""
    return SEED_BASE + 1000 * FAMILIES.index(family) + seed


def draw(
    recipe,
    family: str,
    seed: int,
    k: int,
    test: int,
    noise: float,
    tmp: Path,
    split: str,
    curvature: float = SMOOTH_CURVATURE,
):
    """(demonstrations, test set, out-of-domain instructions) of one draw; the test set is
    encoded like the demonstrations. ``curvature``: a smooth map's (``CodeMap``)."""
    task = recipe.env.task
    base = draw_seed(family, seed)
    if family == "symbolic":
        places = SymbolicPlaces(task, base, k, noise)
        return places.demonstrations(), places.tests(max(1, test // k)), []
    if family == "english":
        places = EnglishPlaces(task, base, k)
        path = tmp / f"english_{task}_{seed}_{k}.jsonl"  # read as a user's file is
        path.write_text("".join(json.dumps(d) + "\n" for d in places.demonstrations()))
        demos = load_instructions(recipe, path)
        rows = places.tests(max(1, test // len(places.places)), split)
        tests = demos.subset([s for s, _ in rows], [g for _, g in rows])
        return demos, tests, list(SPLITS[split][3])
    code_dim = int(torch.randint(3, 13, (), generator=torch.Generator().manual_seed(base)))
    codes = CodeMap(task, family, base, code_dim=code_dim, curvature=curvature)
    return codes.draw(k), codes.draw(test), []


def follow(task: str, test, pipeline, seed: int) -> list[bool]:
    """One episode per test instruction, in turn, from the same env seed: success at the end."""
    env = make_env(task, seed=seed, instructions=test, instruction_order="cycle")
    rollouts = run_episodes(env, pipeline, len(test))
    env.close()
    return [bool(td["next", keys.SUCCESS][-1].item()) for td in rollouts]


def point(recipe, demos, test, out_of_domain: list, seed: int, loo: bool = False) -> dict:
    task = recipe.env.task
    start = time.perf_counter()
    head = fit_distance_head(recipe, demos, zoo_goal_pairs_path(task)).head
    threshold = calibrated_threshold(recipe, head, demos)
    adapt_s = time.perf_counter() - start
    planner = recipe_planner(recipe, head, threshold)
    rows = plan_instructions(demos, planner, test.instructions)
    error = torch.tensor([r["chosen_goal"] for r in rows]).sub(test.goals).norm(dim=-1)
    env = make_env(task, instructions=test)
    agent, _ = load_policy(zoo_path(task), env, task)
    env.close()
    encoder = demos.make_encoder() if demos.kind == "symbolic" else test.make_encoder()
    pipe = instruction_pipeline(encoder, recipe_planner(recipe, head, threshold), agent.actor)
    ok = follow(task, test, pipe, seed)
    oracle = follow(task, test, oracle_pipeline(agent.actor), seed)
    refused = [not r["understood"] for r in plan_instructions(demos, planner, out_of_domain)]
    return {
        **({"leave_one_out": adapt_estimate(recipe, demos)} if loo else {}),
        "success_rate": sum(ok) / len(ok),
        "oracle_success_rate": sum(oracle) / len(oracle),
        "goal_error_m": {
            "median": error.median().item(),
            "p90": error.quantile(0.9).item(),
        },
        "refused_valid": sum(not r["understood"] for r in rows) / len(rows),
        "refused_out_of_domain": sum(refused) / len(refused) if refused else None,
        "adapt_s": adapt_s,
        "tests": len(test),
    }


def adapt_estimate(recipe, demos) -> dict:
    """What ``goalmap adapt`` would have told the user of this set before it was used: its
    leave-one-out goal error (median, worst) and the share of demonstrations within 5 cm."""
    estimate = leave_one_out(recipe, demos, zoo_goal_pairs_path(recipe.env.task))
    error = estimate["goal_error_m"] or {}
    return {
        "median": error.get("median"),
        "max": error.get("max"),
        "within_success_radius": estimate.get("within_success_radius"),
    }


class _GoalOfCode(torch.nn.Module):
    """A test instruction's code → the goal a regressor predicted for it (the env hands over
    the test set's codes, so the nearest row is the code itself)."""

    def __init__(self, codes: torch.Tensor, goals: torch.Tensor):
        super().__init__()
        self.codes, self.goals = codes.float(), goals.float()

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        nearest = torch.cdist(code.float().reshape(-1, self.codes.shape[-1]), self.codes).argmin(-1)
        return self.goals[nearest].reshape(*code.shape[:-1], -1)


def regressor(task: str, demos, test, seed: int | None = None) -> dict | None:
    """The simplest regressor on the same demonstrations, for reference: ridge least squares from
    code to goal (numeric sets; symbolic: each symbol's demonstrated place), its prediction kept
    in the goal box. With ``seed``, the zoo policy is also handed its predicted goals, in the
    pipeline's env states: its success is the pipeline's to match. ``None`` for English (no code
    to regress from)."""
    if demos.kind == "language":
        return None
    if demos.kind == "symbolic":
        predicted = demos.goals[test.codes.squeeze(-1).long()]
    else:
        # the head's own scaling and fit (DistanceHead.fit_demonstrations), on the codes
        x = demos.codes.double()
        mean, spread = x.mean(0), (x - x.mean(0)).pow(2).sum(-1).mean().sqrt().clamp_min(1e-6)
        weight, bias = ridge_fit((x - mean) / spread, demos.goals)
        predicted = ((test.codes.double() - mean) / spread) @ weight + bias
        low, high = goal_box(task)
        predicted = torch.max(torch.min(predicted, high.double()), low.double())
    error = (predicted.float() - test.goals).norm(dim=-1)
    out = {
        "goal_error_median_m": error.median().item(),
        "within_success_radius": (error <= SUCCESS_RADIUS_M).float().mean().item(),
    }
    if seed is not None:
        env = make_env(task, instructions=test)
        agent, _ = load_policy(zoo_path(task), env, task)
        env.close()
        ask = TensorDictModule(
            _GoalOfCode(test.codes, predicted), in_keys=[keys.INSTRUCTION], out_keys=[keys.GOAL]
        )
        ok = follow(task, test, TensorDictSequential(ask, agent.actor), seed)
        out["success_rate"] = sum(ok) / len(ok)
    return out


def ratio(run: dict) -> float:
    return run["success_rate"] / max(run["oracle_success_rate"], 1e-9)


def summarise(res: Results) -> dict:
    groups: dict[str, list[dict]] = {}
    for r in res.data["runs"].values():
        groups.setdefault(f"{r['task']}/{r['family']}/{r['variant']}/{r['k']}", []).append(r)
    out = {}
    for name, runs in sorted(groups.items()):
        ratios = [ratio(r) for r in runs]
        out[name] = {
            "seeds": len(runs),
            "ratio_median": statistics.median(ratios),
            "ratio_worst": min(ratios),
            "success_median": statistics.median(r["success_rate"] for r in runs),
            "oracle_median": statistics.median(r["oracle_success_rate"] for r in runs),
            "goal_error_median_m": statistics.median(r["goal_error_m"]["median"] for r in runs),
            "goal_error_p90_worst_m": max(r["goal_error_m"]["p90"] for r in runs),
            "refused_valid_median": statistics.median(r["refused_valid"] for r in runs),
            "refused_valid_worst": max(r["refused_valid"] for r in runs),
            "refused_out_of_domain_worst": min(
                (
                    r["refused_out_of_domain"]
                    for r in runs
                    if r.get("refused_out_of_domain") is not None
                ),
                default=None,
            ),
            "adapt_s_median": statistics.median(r["adapt_s"] for r in runs),
            # adapt's leave-one-out estimate (--leave-one-out), beside the error it foretells
            "leave_one_out_error_median_m": statistics.median(
                [r["leave_one_out"]["median"] for r in runs if r.get("leave_one_out")]
                or [float("nan")]
            ),
            # the simplest regressor on the same demonstrations: its share of test goals within
            # the success radius, beside the pipeline's ratio to the oracle
            "regressor_within_radius_median": statistics.median(
                [r["regressor"]["within_success_radius"] for r in runs if r.get("regressor")]
                or [float("nan")]
            ),
            # and the zoo policy handed its goals: success over the oracle's, in the same states
            **_spread(
                "regressor_ratio",
                [
                    r["regressor"]["success_rate"] / max(r["oracle_success_rate"], 1e-9)
                    for r in runs
                    if "success_rate" in (r.get("regressor") or {})
                ],
            ),
        }
    return out


def _spread(name: str, values: list[float]) -> dict:
    if not values:
        return {}
    return {f"{name}_median": statistics.median(values), f"{name}_worst": min(values)}


def plot(summary: dict, path: Path) -> None:
    tasks = sorted({name.split("/")[0] for name in summary})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        lines: dict[tuple[str, str], list[tuple[int, float, float]]] = {}
        for name, s in summary.items():
            t, family, variant, k = name.split("/")
            if t == task:
                lines.setdefault((family, variant), []).append(
                    (int(k), s["ratio_median"], s["ratio_worst"])
                )
        for (family, variant), pts in sorted(lines.items()):
            pts.sort()
            ks = [p[0] for p in pts]
            (line,) = ax.plot(
                ks,
                [p[1] for p in pts],
                marker="o",
                linestyle="-" if variant == "default" else ":",
                label=f"{family} ({variant}) median",
            )
            ax.plot(ks, [p[2] for p in pts], marker="v", linestyle="none", color=line.get_color())
        ax.set_xscale("log", base=2)
        _label(ax, task, "demonstrations k", "pipeline / oracle success (v: worst seed)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _label(ax, task: str, xlabel: str, ylabel: str) -> None:
    ax.set_ylim(0, 1.1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(task)
    ax.legend(fontsize=7)


def curvature_of(family: str) -> float | None:
    """A smooth family's curvature (``smooth``: the family's own, ``smooth-cX``: X), else None."""
    if family == "smooth":
        return SMOOTH_CURVATURE
    if family.startswith("smooth-c"):
        return float(family[len("smooth-c") :])
    return None


def plot_curvature(summary: dict, path: Path) -> None:
    """At each task's k = 8, library head: pipeline and ridge-followed ratios against the smooth
    maps' curvature, where more than one curvature was run."""
    points: dict[str, list[tuple[float, dict]]] = {}
    for name, s in summary.items():
        task, family, variant, k = name.split("/")
        c = curvature_of(family)
        if c is not None and variant == "default" and k == "8":
            points.setdefault(task, []).append((c, s))
    tasks = sorted(t for t, pts in points.items() if len(pts) > 1)
    if not tasks:
        return
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        pts = sorted(points[task], key=lambda p: p[0])
        arms = (("ratio", "pipeline", "o-", "v"), ("regressor_ratio", "ridge followed", "s--", "x"))
        for color, (field, name, *styles) in enumerate(arms):
            have = [(c, s) for c, s in pts if f"{field}_median" in s]
            for stat, style in zip(("median", "worst"), styles, strict=True):
                ax.plot(
                    [c for c, _ in have],
                    [s[f"{field}_{stat}"] for _, s in have],
                    style,
                    color=f"C{color}",
                    label=f"{name} {stat}",
                )
        ax.axhline(0.9, color="grey", linewidth=0.8, linestyle=":")
        _label(
            ax,
            task,
            "smooth map's curvature (1.5: the benchmark's smooth family)",
            "success / oracle, k = 8",
        )
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["FetchReach-v4", "FetchPush-v4"])
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--ks", default="8")
    p.add_argument("--seeds", type=int, default=8, help="draws per task, family and k")
    p.add_argument("--variants", default="default", help=f"of {', '.join(VARIANTS)}")
    p.add_argument("--test", type=int, default=32, help="unseen instructions per draw")
    p.add_argument("--noise", type=float, default=0.01, help="symbolic demonstrations' noise (m)")
    p.add_argument(
        "--english-split",
        choices=sorted(SPLITS),
        default="final",
        help="held-out English phrasings: final and fresh (reported) or dev (looked at while developing)",
    )
    p.add_argument(
        "--curvature",
        type=float,
        default=SMOOTH_CURVATURE,
        help="smooth maps' curvature (the family's own: %(default)s; smaller: closer to affine); "
        "other values are stored as family smooth-cX, on the same draws",
    )
    p.add_argument("--override", nargs="*", default=[], help="recipe overrides for every run")
    p.add_argument(
        "--leave-one-out",
        action="store_true",
        help="also make goalmap adapt's leave-one-out estimate of each numeric set (k more heads)",
    )
    p.add_argument("--out", type=Path, default=RESULTS / "instruction_sets.json")
    a = p.parse_args(argv)
    families = [f for f in a.families.split(",") if f]
    variants = [v for v in a.variants.split(",") if v]
    for name, valid in ((families, FAMILIES), (variants, VARIANTS)):
        bad = [x for x in name if x not in valid]
        if bad:
            p.error(f"unknown {bad}; valid: {', '.join(valid)}")
    if not 0 < a.curvature < float("inf"):
        p.error(f"--curvature {a.curvature}: valid is a positive number")
    res = Results(
        a.out,
        {
            "command": "python benchmarks/instruction_sets.py "
            + " ".join(sys.argv[1:] if argv is None else argv),
            "seed_base": SEED_BASE,
            "variants": VARIANTS,
        },
    )
    torch.set_num_threads(1)
    for task in a.tasks:
        for family in families:
            for k in [int(k) for k in a.ks.split(",") if k]:
                for seed in range(a.seeds):
                    for variant in variants:
                        key = f"{task}/{family}/{variant}/{k}/{seed}"
                        label = family
                        if family == "english" and a.english_split != "final":
                            key += f"/{a.english_split}"
                            label = f"{family}-{a.english_split}"
                        if family == "smooth" and a.curvature != SMOOTH_CURVATURE:
                            key += f"/c{a.curvature:g}"
                            label = f"{family}-c{a.curvature:g}"
                        done = res.data["runs"].get(key)
                        loo = a.leave_one_out and family in ("affine", "smooth")
                        # a stored run may lack what a later version records: only that is made
                        lacks_reference = family != "english" and "success_rate" not in (
                            (done or {}).get("regressor") or {}
                        )
                        lacks_loo = loo and "leave_one_out" not in (done or {})
                        if done is not None and not lacks_reference and not lacks_loo:
                            continue
                        seed_everything(seed)
                        overrides = [*VARIANTS[variant], *a.override]
                        if family == "english":
                            overrides.append("instructions.encoder=language")
                        recipe = recipe_for(task, seed, overrides)
                        with tempfile.TemporaryDirectory() as tmp:
                            drawn = draw(
                                recipe,
                                family,
                                seed,
                                k,
                                a.test,
                                a.noise,
                                Path(tmp),
                                a.english_split,
                                a.curvature,
                            )
                        reference = regressor(task, drawn[0], drawn[1], SEED_BASE + seed)
                        if done is not None:
                            added = {"regressor": reference} if lacks_reference else {}
                            if lacks_loo:
                                added["leave_one_out"] = adapt_estimate(recipe, drawn[0])
                            res.put(key, {**done, **added})
                            continue
                        run = point(recipe, *drawn, SEED_BASE + seed, loo)
                        res.put(
                            key,
                            {
                                "task": task,
                                "family": label,
                                "variant": variant,
                                "k": k,
                                "seed": seed,
                                "code_dim": drawn[0].embedding_dim,
                                **run,
                                "regressor": reference,
                            },
                        )
                        print(key, f"{ratio(run):.2f}", run["goal_error_m"], flush=True)
    res.data["summary"] = summarise(res)
    res.save()
    plot(res.data["summary"], a.out.with_suffix(".png"))
    plot_curvature(res.data["summary"], a.out.with_name(a.out.stem + "_curvature.png"))
    for name, s in res.data["summary"].items():
        print(
            f"{name}: ratio median {s['ratio_median']:.2f} worst {s['ratio_worst']:.2f} "
            f"goal error {1000 * s['goal_error_median_m']:.0f} mm ({s['seeds']} seeds)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
