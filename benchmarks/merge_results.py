"""Gathers the runs of results files made elsewhere into one results file.

    python benchmarks/merge_results.py runs/tree/benchmarks/results/data_efficiency_pnp.json \
        --into benchmarks/results/data_efficiency.json --only method=ours
    python benchmarks/data_efficiency.py --replot

Long experiment points run from worktrees pinned at one commit, or on other machines, each
writing its own results file; the figures and ratios are drawn from one. Each run moves with its
own commit and processor (a results file gathers runs of several commits and machines), and
each source's command joins the target's ``earlier_commands``, so that every run still says
what made it. The target keeps its own commit and machine: a merge measures nothing, and the
figure is redrawn from the merged file by the script's ``--replot``.

A run key both files hold with different contents is refused (one line, exit 2) unless
``--replace`` is given; the target is written only once every source has been read.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from _experiments import Results


def read_runs(path: Path) -> dict:
    """A results file's contents, or ValueError naming the file and what was expected."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such results file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a JSON results file ({err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("runs"), dict):
        raise ValueError(f"{path}: a results file holds a 'runs' mapping; this one has none")
    return data


def parse_only(pairs: list[str]) -> dict[str, str]:
    """``--only field=value`` pairs; ValueError for one without '='."""
    out = {}
    for pair in pairs:
        field, sep, value = pair.partition("=")
        if not sep or not field:
            raise ValueError(f"--only {pair!r}: expected FIELD=VALUE, e.g. method=ours")
        out[field] = value
    return out


def merge(sources: list[Path], into: Path, only: dict[str, str], replace: bool) -> list[str]:
    """Moves the runs of ``sources`` that match ``only`` into ``into``; the keys moved.
    ValueError, with ``into`` untouched, for an unreadable file or a conflicting key."""
    read_runs(into)  # the target must be a results file already
    res = Results(into, {}, measured=False)
    earlier = list(res.data.get("earlier_commands", []))
    moved: dict[str, dict] = {}
    for src in sources:
        data = read_runs(src)
        for key, run in data["runs"].items():
            if any(str(run.get(f)) != v for f, v in only.items()):
                continue
            held = res.data["runs"].get(key, moved.get(key))
            if held is not None and held != run and not replace:
                raise ValueError(
                    f"{src}: run {key!r} differs from the one {into} holds; "
                    "pass --replace to take the source's, or --only to leave it out"
                )
            moved[key] = run
        for command in [*data.get("earlier_commands", []), data.get("command")]:
            if command and command != res.data.get("command") and command not in earlier:
                earlier.append(command)
    res.data["runs"].update(moved)
    res.data["earlier_commands"] = earlier
    res.save()
    return list(moved)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sources", nargs="+", type=Path, help="results files whose runs move")
    p.add_argument("--into", type=Path, required=True, help="the results file that gathers them")
    p.add_argument(
        "--only",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="move only the runs whose field has this value (method=ours, task=FetchPush-v4)",
    )
    p.add_argument(
        "--replace", action="store_true", help="a key both files hold takes the source's run"
    )
    a = p.parse_args(argv)
    try:
        moved = merge(a.sources, a.into, parse_only(a.only), a.replace)
    except ValueError as err:
        print(f"merge_results: {err}", file=sys.stderr)
        return 2
    print(f"merge_results: {len(moved)} run(s) into {a.into}: {', '.join(moved) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
