"""Stage 1: train the distance head from 4-tuples (c, g, g′, g*).

g is a goal the policy was asked for and g′ the goal it reached (the policy's own goal-reaching
data, recorded at the end of policy training, so no new env interaction); c and g* come from the
demonstrations. Every (g, g′) pair is crossed with every demonstration:

    d = ‖g′ − g*‖₂                       (paper Eq. 1)
    L = ‖Dist(c, g) − d‖₂²  (batch mean)  (paper Eq. 2)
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


@dataclass
class DistanceResult:
    head: DistanceHead
    final_loss: float
    wall_time_s: float
    tuples: int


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
    head = DistanceHead(
        tuples[keys.INSTRUCTION_EMBEDDING].shape[-1], goal_low, goal_high, cfg.num_cells, cfg.output
    ).to(device)
    tuples = tuples.to(device)
    optim = torch.optim.Adam(head.parameters(), lr=cfg.lr)
    n = tuples.shape[0]
    for step in tqdm(range(cfg.steps), desc="distance head", disable=not progress):
        batch = tuples[torch.randint(n, (min(cfg.batch_size, n),), device=tuples.device)]
        loss = distance_loss(head, batch)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if logger is not None and step % 100 == 0:
            logger.log_scalar("loss/distance", loss.item(), step=step)
    with torch.no_grad():
        final = distance_loss(head, tuples).item()
    return DistanceResult(head, final, time.perf_counter() - start, n)
