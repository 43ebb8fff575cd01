"""Every figure under results/ redrawn from its JSON, by the plot function of the script that
made it: no measurement runs.

    python benchmarks/figures.py [NAME ...]

NAME: a results file stem (``data_efficiency``, ``cem_search``, …); none: every JSON that has a
figure. Results without one (``reproducibility.json``, ``zoo_reproduce.json``, the zoo's
summaries) are listed as such.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from _common import RESULTS


def _results(path: Path):
    from _experiments import Results

    return Results(path, {}, measured=False)


def _by_runs(module: str, columns):
    def draw(path: Path) -> None:
        res = _results(path)
        importlib.import_module(module).plot(res, columns(res), path.with_suffix(".png"))

    return draw


def _by_result(module: str, part: str | None = None):
    def draw(path: Path) -> None:
        result = json.loads(path.read_text())
        importlib.import_module(module).plot(
            result[part] if part else result, path.with_suffix(".png")
        )

    return draw


def _instruction_sets(path: Path) -> None:
    module = importlib.import_module("instruction_sets")
    summary = json.loads(path.read_text())["summary"]
    module.plot(summary, path.with_suffix(".png"))
    if path.stem == "instruction_sets":
        module.plot_curvature(summary, path.with_name(path.stem + "_curvature.png"))


def _throughput(path: Path) -> None:
    importlib.import_module("throughput").plot(json.loads(path.read_text()))


def _update_pairs(path: Path) -> None:
    importlib.import_module("update_pairs").plot(json.loads(path.read_text()), path.stem)


# results file stem (or its prefix, for the families of one script) -> how it is drawn
DRAW = {
    "data_efficiency": _by_runs("data_efficiency", lambda res: res.distinct("task")),
    "adapt_instructions": _by_runs("adapt_instructions", lambda res: res.distinct("task")),
    "adapt_action_space": _by_runs(
        "adapt_action_space",
        lambda res: [(t, f) for t, f in res.distinct("task", "frame") if f is not None],
    ),
    "baseline_speed": _by_result("baseline_speed"),
    "code_map_bound": _by_result("code_map_bound", "summary"),
    "instruction_sets": _instruction_sets,
    "own_task_instructions": _by_result("own_task_instructions"),
    "ray_collection": _by_result("ray_collection"),
    "throughput": _throughput,
    "training_speed": _by_result("training_speed"),
    "update_pairs": _update_pairs,
    "her_sampling": _by_result("her_sampling"),
    "resume_cost": _by_result("resume_cost"),
    "update_precision": _by_result("update_precision"),
    "policy_learning": _by_result("policy_learning"),
    "cem_search": _by_result("cem_search"),
    "zoo_pipeline": _by_result("zoo_pipeline"),
    "concurrent_runs": _by_result("concurrent_runs"),
    "stage2_screen": _by_result("stage2_screen"),
    "adapt_speed": _by_result("adapt_speed"),
    "goal_motion": _by_result("goal_motion"),
    "goal_height": _by_result("goal_height"),
}


def drawer(stem: str):
    """How a results file is drawn: its own stem's entry, else its script's (the longest
    prefix: ``training_speed_task_floor`` → ``training_speed``); ``None`` without a figure."""
    for name in sorted(DRAW, key=len, reverse=True):
        if stem == name or stem.startswith(name + "_"):
            return DRAW[name]
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("names", nargs="*", help="results file stems; none: all")
    a = p.parse_args(argv)
    paths = sorted(RESULTS.glob("*.json"))
    if a.names:
        known = {path.stem for path in paths}
        unknown = [n for n in a.names if n not in known]
        if unknown:
            p.error(f"no results file {unknown}; valid: {', '.join(sorted(known))}")
        paths = [path for path in paths if path.stem in a.names]
    for path in paths:
        draw = drawer(path.stem)
        if draw is None:
            print(f"{path.name}: no figure")
            continue
        draw(path)
        print(f"{path.name} -> {path.with_suffix('.png').name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
