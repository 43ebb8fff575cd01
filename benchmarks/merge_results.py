"""Gathers the runs of results files made elsewhere into one results file.

    python benchmarks/merge_results.py runs/tree/benchmarks/results/data_efficiency_pnp.json \
        --into benchmarks/results/data_efficiency.json --only method=ours
    python benchmarks/data_efficiency.py --replot

Long experiment points run from worktrees pinned at one commit, or on other machines, each
writing its own results file; the figures and ratios are drawn from one. Each run moves with its
own commit and processor (a results file gathers runs of several commits and machines; a run
recorded before runs carried them takes its file's), and each source that brings a run joins
its command to the target's ``earlier_commands``, so that every run still says what made it. The
target, an existing results file of the same script, keeps its own commit and machine: a merge
measures nothing, and its ratios and figure stay as they were until the script's ``--replot``.

``--only FIELD=VALUE``, repeated for more, moves the runs whose fields all match; a field given
twice takes either value. A run key both files hold with different contents, a source of
another script, a filter that selects none of a source's runs, or a learning curve evaluated at
other points than the target's seeds of it (another budget or period: their median curve
would keep only the points both have) is refused (one line, exit 2), and the target is written
only once every source has been read.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from _experiments import Results, read_results, script_of


def parse_only(pairs: list[str]) -> dict[str, set[str]]:
    """``--only field=value`` pairs: the values one field may take (a field given twice takes
    either value; different fields must all match); ValueError for a pair without '='."""
    out: dict[str, set[str]] = {}
    for pair in pairs:
        field, sep, value = pair.partition("=")
        if not sep or not field:
            raise ValueError(f"--only {pair!r}: expected FIELD=VALUE, e.g. method=ours")
        out.setdefault(field, set()).add(value)
    return out


def matches(run: dict, only: dict[str, set[str]]) -> bool:
    return all(str(run.get(field)) in values for field, values in only.items())


def evaluated_at(run: dict) -> tuple | None:
    """The episodes a run with a learning curve was evaluated at, the points a median curve
    pairs across seeds (None for a run without a curve)."""
    return tuple(p.get("episodes") for p in run["curve"]) if run.get("curve") else None


def curve_of(run: dict) -> tuple:
    """The median curve a run is drawn into: its task's method, in its frame if any."""
    return run.get("task"), run.get("method"), run.get("frame")


def check_grids(merged: dict[str, dict], moved: dict[str, dict], into: Path) -> None:
    """ValueError where a curve the merge touches would hold seeds evaluated at other points
    than each other: a median curve keeps only the points every seed has, so a run of
    another budget or evaluation period would silently cut the figure short or empty it."""
    groups: dict[tuple, dict[tuple, str]] = {}
    for key, run in merged.items():
        if (grid := evaluated_at(run)) is not None:
            groups.setdefault(curve_of(run), {}).setdefault(grid, key)
    for key in moved:
        grid = evaluated_at(merged[key])
        other = next(
            (g for g in groups.get(curve_of(merged[key]), {}).items() if g[0] != grid), None
        )
        if grid is not None and other is not None:
            raise ValueError(
                f"run {key!r} was evaluated at {len(grid)} points to {grid[-1]:,} episodes, "
                f"{other[1]!r} at {len(other[0])} to {other[0][-1]:,}: one median curve cannot "
                f"hold both; merge it into a results file of its own ({into} is untouched)"
            )


def merge(
    sources: list[Path], into: Path, only: dict[str, set[str]], replace: bool
) -> tuple[list[str], int]:
    """Moves the runs of ``sources`` that match ``only`` into ``into``: the keys that changed
    there (new or replaced) and how many were already there as they are. ValueError, with
    ``into`` untouched, for an unreadable file, another script's, a filter that selects
    nothing, or a conflicting key."""
    script = script_of(read_results(into))
    res = Results(into, {}, measured=False)
    earlier = list(res.data.get("earlier_commands", []))
    moved: dict[str, dict] = {}
    by_task: dict[str, dict] = {}
    selected = 0
    for src in sources:
        data = read_results(src, script)
        chosen = {k: r for k, r in data["runs"].items() if matches(r, only)}
        if not chosen:
            fields = sorted({f for r in data["runs"].values() for f in r})
            raise ValueError(
                f"{src}: no run matches --only "
                + " ".join(f"{f}={v}" for f, vs in sorted(only.items()) for v in sorted(vs))
                + (f" (its runs' fields: {', '.join(fields)})" if fields else " (it has no runs)")
            )
        # a run recorded before runs carried their own commit and processor keeps its file's
        made = {"commit": data.get("commit"), "cpu": (data.get("machine") or {}).get("cpu_model")}
        selected += len(chosen)
        for key, as_stored in chosen.items():
            run = {**{k: v for k, v in made.items() if v is not None}, **as_stored}
            held = res.data["runs"].get(key, moved.get(key))
            if held == as_stored:  # the same run: it keeps what the target says of it
                continue
            if held is not None and held != run and not replace:
                raise ValueError(
                    f"{src}: run {key!r} differs from the one {into} holds; pass --replace to "
                    "take the source's, or an --only that selects the other runs"
                )
            moved[key] = run
        brought = [k for k in chosen if k in moved]
        if not brought:  # a source that brings nothing new says nothing
            continue
        for command in [*data.get("earlier_commands", []), data.get("command")]:
            if command and command != res.data.get("command") and command not in earlier:
                earlier.append(command)
        # what a script records of each task's last invocation (its command, its budget)
        for task in {chosen[k].get("task") for k in brought} & set(data.get("by_task", {})):
            by_task[task] = data["by_task"][task]
    check_grids({**res.data["runs"], **moved}, moved, into)
    changed = [k for k, r in moved.items() if res.data["runs"].get(k) != r]
    if changed:  # nothing new leaves the target as it was, byte for byte
        res.data["runs"].update(moved)
        res.data["earlier_commands"] = earlier
        if by_task:
            res.data.setdefault("by_task", {}).update(by_task)
        res.save()
    return changed, selected - len(changed)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sources", nargs="+", type=Path, help="results files whose runs move")
    p.add_argument("--into", type=Path, required=True, help="the results file that gathers them")
    p.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="move only the runs whose field has this value; repeat it for more "
        "(--only method=ours --only task=FetchPush-v4: both; --only method=rl_A --only "
        "method=rl_scratch: either)",
    )
    p.add_argument(
        "--replace", action="store_true", help="a key both files hold takes the source's run"
    )
    a = p.parse_args(argv)
    try:
        changed, kept = merge(a.sources, a.into, parse_only(a.only), a.replace)
    except ValueError as err:
        print(f"merge_results: {err}", file=sys.stderr)
        return 2
    print(
        f"merge_results: {len(changed)} run(s) new or replaced in {a.into}"
        + (f": {', '.join(changed)}" if changed else "")
        + (f"; {kept} already there as they are" if kept else "")
        + ". Its ratios and figure are redrawn by the script's --replot."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
