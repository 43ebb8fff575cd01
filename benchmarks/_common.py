"""What every benchmark result carries: the commit and the machine it was measured on
(``torchrl_goalmap.record.write_result``, the one writer of result files), and the machine's own
speed (a raw gymnasium loop), so that seconds from two machines can be told apart."""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

from torchrl_goalmap.record import commit, machine, write_result

RESULTS = Path(__file__).parent / "results"


def named_run_dirs(specs: list[str], script: str, needs: str | None = None) -> dict[str, Path]:
    """``NAME=RUN_DIR`` arguments as ``{name: run_dir}``. A malformed one, or a directory without
    the file ``needs``, is one line on stderr naming it and exit 2, before anything runs."""
    runs = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path or (needs and not Path(path, needs).is_file()):
            of = f" of a run with a {needs}" if needs else ""
            print(f"{script}: {spec!r}; expected NAME=RUN_DIR{of}", file=sys.stderr)
            raise SystemExit(2)
        runs[name] = Path(path)
    return runs


__all__ = [
    "RESULTS",
    "commit",
    "machine",
    "named_run_dirs",
    "raw_loop",
    "raw_steps_per_s",
    "speed_at_start",
    "write_json",
    "write_result",
]


def write_json(name: str, payload: dict) -> Path:
    """``results/NAME`` with the machine's own speed beside its description: one raw
    gymnasium loop's steps/s, measured once per process (at its first result, or earlier where
    a script asks :func:`speed_at_start` first)."""
    return write_result(RESULTS / name, {"raw_steps_per_s": speed_at_start(), **payload})


@functools.cache
def speed_at_start() -> float:
    """:func:`raw_steps_per_s`, once per process."""
    return raw_steps_per_s()


def raw_loop(pool: list, steps: int) -> float:
    """Steps/s of the gymnasium envs of ``pool`` stepped in turn with random actions (at least
    ``steps``)."""
    n, t0 = 0, time.perf_counter()
    while n < steps:
        for env in pool:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        n += len(pool)
    return n / (time.perf_counter() - t0)


def raw_steps_per_s(task: str = "FetchReach-v4", steps: int = 2000) -> float:
    """The machine's speed as a result file records it: one plain gymnasium env of ``task``
    (``gym.make``) stepped with random actions on one core."""
    import gymnasium as gym

    from torchrl_goalmap.envs.fetch import _register_fetch

    _register_fetch()
    env = gym.make(task)
    env.reset(seed=0)
    env.action_space.seed(0)
    rate = raw_loop([env], steps)
    env.close()
    return rate
