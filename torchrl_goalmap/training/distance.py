"""Stage 1: train the distance head from 4-tuples (c, g, g′, g*).

g is a goal the policy was asked for and g′ the goal it reached (the policy's own goal-reaching
data, recorded at the end of policy training, so no new env interaction); c and g* come from the
demonstrations. Every (g, g′) pair is crossed with every demonstration:

    d = ‖g′ − g*‖₂                       (paper Eq. 1)
    L = ‖Dist(c, g) − d‖₂²  (batch mean)  (paper Eq. 2)

A separable head trains on all but ``distance.calibration_pairs`` of the pairs; the pairs held
out set how much of r(g)'s correction of the asked goal the planner trusts (the part of the
policy's offsets that a fit predicts on pairs it did not see).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tqdm import tqdm

from torchrl_goalmap import keys
from torchrl_goalmap.config import DistanceConfig
from torchrl_goalmap.data.instructions import InstructionSet
from torchrl_goalmap.modules.distance_head import DistanceHead
from torchrl_goalmap.training.optim import adam_implementation


def build_tuples(instructions: InstructionSet, pairs: TensorDict, encoder) -> TensorDict:
    """All (c, g, g′, g*) with the target distance d, as one flat tensordict."""
    n_demo, n_pair = len(instructions), pairs.shape[0]
    demo = TensorDict({keys.INSTRUCTION: instructions.codes}, batch_size=[n_demo])
    embedding = encoder(demo)[keys.INSTRUCTION_EMBEDDING]
    asked, reached = pairs["asked_goal"], pairs["reached_goal"]
    target = instructions.goals
    return (
        TensorDict(
            {
                keys.INSTRUCTION_EMBEDDING: embedding[:, None].expand(n_demo, n_pair, -1),
                keys.GOAL: asked[None].expand(n_demo, n_pair, -1),
                "reached_goal": reached[None].expand(n_demo, n_pair, -1),
                keys.TARGET_GOAL: target[:, None].expand(n_demo, n_pair, -1),
                "target_distance": (reached[None] - target[:, None]).norm(dim=-1, keepdim=True),
            },
            batch_size=[n_demo, n_pair],
        )
        .reshape(-1)
        .contiguous()
    )


def distance_loss(head: DistanceHead, batch: TensorDict) -> torch.Tensor:
    """Paper Eq. 2: squared error between Dist(c, g) and d = ‖g′ − g*‖."""
    pred = head.distance(batch[keys.INSTRUCTION_EMBEDDING], batch[keys.GOAL])
    return (pred - batch["target_distance"]).pow(2).mean()


def anchored_loss(head: DistanceHead, batch: TensorDict, anchor_weight: float) -> torch.Tensor:
    """Eq. 2 plus the separable head's two halves held to what they stand for: r(g) to g′ and
    s(c) to g*, weighted by ``anchor_weight``.

    Eq. 2 constrains only ‖r(g) − s(c)‖, which any rigid motion of both halves leaves unchanged:
    a head can fit every tuple while s(c) sits centimetres away from g*, and then s of an
    unseen instruction is extrapolated in that drifted frame. The tuples hold g′ and g*, so the
    frame is pinned for free.
    """
    net = head.module
    reached = net._reached(batch[keys.GOAL])
    demonstrated = net._demonstrated(batch[keys.INSTRUCTION_EMBEDDING])
    pred = torch.linalg.vector_norm(reached - demonstrated, dim=-1, keepdim=True)
    anchors = (reached - batch["reached_goal"]).pow(2).sum(-1) + (
        demonstrated - batch[keys.TARGET_GOAL]
    ).pow(2).sum(-1)
    return (pred - batch["target_distance"]).pow(2).mean() + anchor_weight * anchors.mean()


# Fewer held-out pairs than this estimate r's gain too loosely: the correction is kept whole.
MIN_CALIBRATION_PAIRS = 10


@dataclass
class DistanceResult:
    head: DistanceHead
    final_loss: float
    wall_time_s: float
    tuples: int
    # the gain of r's correction the planner uses (``None``: the head has no r) and where it came
    # from, so that a summary says why a gain is not estimated
    reached_gain: float | None = None
    reached_gain_from: str = ""


def split_pairs(tuples: TensorDict, fraction: float) -> tuple[TensorDict, TensorDict | None]:
    """The tuples of all but ``fraction`` of the distinct (g, g′) pairs, and the held-out pairs
    (``asked_goal``, ``reached_goal``), or ``None`` when too few would be held out."""
    pairs = torch.cat([tuples[keys.GOAL], tuples["reached_goal"]], -1)
    distinct, pair_of = pairs.unique(dim=0, return_inverse=True)
    held = round(fraction * distinct.shape[0])
    if held < MIN_CALIBRATION_PAIRS:
        return tuples, None
    out = torch.zeros(distinct.shape[0], dtype=torch.bool)
    out[torch.randperm(distinct.shape[0])[:held]] = True
    g = tuples[keys.GOAL].shape[-1]
    held_out = TensorDict(
        {"asked_goal": distinct[out, :g], "reached_goal": distinct[out, g:]}, batch_size=[held]
    )
    return tuples[~out[pair_of]], held_out


def train_distance_head(
    tuples: TensorDict,
    goal_low: torch.Tensor,
    goal_high: torch.Tensor,
    cfg: DistanceConfig,
    *,
    progress: bool = True,
    logger=None,
    device: torch.device | str = "cpu",
) -> DistanceResult:
    start = time.perf_counter()
    held_out = None
    if cfg.output != "separable":
        gain_from = f"distance.output={cfg.output!r} has no r(g) to correct the asked goal"
    elif cfg.calibration_pairs <= 0:
        gain_from = "distance.calibration_pairs=0: r's correction kept whole, not estimated"
    else:
        tuples, held_out = split_pairs(tuples, cfg.calibration_pairs)
        gain_from = (
            f"distance.calibration_pairs={cfg.calibration_pairs} of the distinct (g, g′) pairs "
            f"hold out fewer than {MIN_CALIBRATION_PAIRS}: r's correction kept whole, not "
            "estimated"
            if held_out is None
            else f"{held_out.shape[0]} held-out (g, g′) pairs"
        )
    embeddings = tuples[keys.INSTRUCTION_EMBEDDING]
    head = DistanceHead(
        embeddings.shape[-1],
        goal_low,
        goal_high,
        cfg.num_cells,
        cfg.output,
        cfg.instruction_path,
    )
    demos = torch.cat([embeddings, tuples[keys.TARGET_GOAL]], -1).unique(dim=0)
    head.fit_demonstrations(demos[:, : embeddings.shape[-1]], demos[:, embeddings.shape[-1] :])
    head = head.to(device)
    tuples = tuples.to(device)
    residual = {id(p) for p in head.residual_parameters()}
    groups = [
        {"params": [p for p in head.parameters() if id(p) not in residual], "weight_decay": 0.0},
        {
            "params": [p for p in head.parameters() if id(p) in residual],
            "weight_decay": cfg.residual_weight_decay,
        },
    ]
    optim = torch.optim.AdamW(
        [g for g in groups if g["params"]],
        lr=cfg.lr,
        **adam_implementation([p for g in groups for p in g["params"]]),
    )
    anchored = cfg.output == "separable" and cfg.anchor_weight > 0
    n = tuples.shape[0]
    for step in tqdm(range(cfg.steps), desc="distance head", disable=None if progress else True):
        batch = tuples[torch.randint(n, (min(cfg.batch_size, n),), device=tuples.device)]
        if anchored:
            loss = anchored_loss(head, batch, cfg.anchor_weight)
        else:
            loss = distance_loss(head, batch)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if logger is not None and step % 100 == 0:
            logger.log_scalar("loss/distance", loss.item(), step=step)
    gain = head.module.reached_gain.item() if cfg.output == "separable" else None
    if held_out is not None:
        held_out = held_out.to(device)
        gain = head.calibrate_reached(held_out["asked_goal"], held_out["reached_goal"])
    with torch.no_grad():
        final = distance_loss(head, tuples).item()
    return DistanceResult(head, final, time.perf_counter() - start, n, gain, gain_from)
