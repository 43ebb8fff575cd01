"""Training the spatial-language prior that English instructions are read through
(:mod:`torchrl_goalmap.modules.language`)."""

from __future__ import annotations

from pathlib import Path

import torch

from torchrl_goalmap.data.instructions import load_demonstrations
from torchrl_goalmap.envs import goal_box
from torchrl_goalmap.errors import GoalmapError
from torchrl_goalmap.modules.language import SentenceEmbedder, axis_levels, save_prior, train_prior


def build_prior(
    demos: str | Path,
    task: str,
    out: str | Path,
    *,
    steps: int = 800,
    hidden: int = 64,
    seed: int = 0,
    command: str = "",
    model: str = "",
) -> dict:
    """Trains the prior on an English demonstrations file and saves it with the familiarity set;
    ``model``: the sentence model it reads (``instructions.model``; ``""``: the bundled one)."""
    demos_set = load_demonstrations(demos)  # read as plain strings: the prior is what is built
    if demos_set.kind != "symbolic":
        raise GoalmapError(
            f"{demos}: the language prior needs English sentences, not {demos_set.kind} codes"
        )
    embedder = SentenceEmbedder(name=model)
    low, high = goal_box(task)
    prior = train_prior(
        demos_set.instructions,
        demos_set.goals,
        low,
        high,
        steps=steps,
        hidden=hidden,
        seed=seed,
        embedder=embedder,
    )
    with torch.no_grad():
        phrases, mask = embedder.phrases(demos_set.instructions)
        accuracy = (
            (prior(phrases, mask).argmax(-1) == axis_levels(demos_set.goals, low, high))
            .float()
            .mean()
        )
    meta = {
        "trained_on": Path(demos).name,
        "task_box": task,
        "sentences": len(demos_set),
        "train_axis_accuracy": accuracy.item(),
        "command": command,
    }
    known = embedder(list(dict.fromkeys(demos_set.instructions)))
    save_prior(prior, known, out, model=model, **meta)
    return meta
