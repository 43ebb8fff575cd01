"""One place that seeds every random stream a run draws from."""

from __future__ import annotations

import random

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seeds torch's, numpy's and Python's global generators (envs are seeded by their
    factories). Nothing in the library draws from Python's; seeding it too makes a checkpoint's
    copy of it the same in a run and in its resumption."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


class Seeds:
    """The seed of each random stream of a run, named once, derived from the recipe's ``seed``.

    Streams are apart by 10,000 so that the collector's seeds (``collector(env_steps)``: the
    base plus the env steps done, each worker's envs one up from there) never meet another
    stream's within a run's first 10,000 resumes or workers.
    """

    STREAMS = {
        "eval_env": 10_000,  # training's deterministic evaluations
        "instruction_eval": 20_000,  # the instruction pipeline's evaluations
        "follow": 30_000,  # the episodes of goalmap follow and adapt's evaluation lines
        "expert": 40_000,  # the expert's episodes behaviour cloning learns from
        "pairs": 50_000,  # the (asked, reached) goal pairs of an experiment's head
        "planner": 60_000,  # the planner's own generator, drawn afresh for every plan
    }

    def __init__(self, base: int):
        self.base = base

    def __getattr__(self, name: str) -> int:
        try:
            return self.base + self.STREAMS[name]
        except KeyError:
            raise AttributeError(name) from None

    def collector(self, env_steps: int) -> int:
        """The collector's seed once ``env_steps`` are done (a resumed run does not replay the
        episodes it already collected)."""
        return self.base + env_steps
