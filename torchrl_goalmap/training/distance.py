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

import copy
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
    return anchored_terms(
        net._reached(batch[keys.GOAL]),
        net._demonstrated(batch[keys.INSTRUCTION_EMBEDDING]),
        batch["target_distance"],
        batch["reached_goal"],
        batch[keys.TARGET_GOAL],
        anchor_weight,
    )


def anchored_terms(reached, demonstrated, target_distance, reached_goal, target_goal, weight):
    """:func:`anchored_loss` on plain tensors: r(g), s(c), d ``(…, 1)``, g′ and g*."""
    pred = torch.linalg.vector_norm(reached - demonstrated, dim=-1, keepdim=True)
    anchors = (reached - reached_goal).pow(2).sum(-1) + (demonstrated - target_goal).pow(2).sum(-1)
    return (pred - target_distance).pow(2).mean() + weight * anchors.mean()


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


def _new_head(tuples: TensorDict, goal_low, goal_high, cfg: DistanceConfig):
    """A fresh head for ``tuples``, its calibration pairs held out: ``(head, training tuples,
    held-out pairs or None, where the gain of r's correction comes from)``."""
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
    return head, tuples, held_out, gain_from


def _adamw(named_params: list, residual_names: set, cfg: DistanceConfig) -> torch.optim.AdamW:
    """AdamW with decoupled weight decay on the residual corrections alone."""
    groups = [
        {"params": [p for k, p in named_params if k not in residual_names], "weight_decay": 0.0},
        {
            "params": [p for k, p in named_params if k in residual_names],
            "weight_decay": cfg.residual_weight_decay,
        },
    ]
    return torch.optim.AdamW(
        [g for g in groups if g["params"]],
        lr=cfg.lr,
        **adam_implementation([p for _, p in named_params]),
    )


def _residual_names(head: DistanceHead) -> set[str]:
    residual = {id(p) for p in head.residual_parameters()}
    return {k for k, p in head.module.named_parameters() if id(p) in residual}


def _finished(head, tuples, held_out, cfg, gain_from, start, device) -> DistanceResult:
    """The trained head calibrated on its held-out pairs, with its final loss."""
    gain = head.module.reached_gain.item() if cfg.output == "separable" else None
    if held_out is not None:
        held_out = held_out.to(device)
        gain = head.calibrate_reached(held_out["asked_goal"], held_out["reached_goal"])
    with torch.no_grad():
        final = distance_loss(head, tuples).item()
    return DistanceResult(
        head, final, time.perf_counter() - start, tuples.shape[0], gain, gain_from
    )


# the columns a training step reads, in the order _FoldLoss takes them
_STEP_KEYS = (
    keys.INSTRUCTION_EMBEDDING,
    keys.GOAL,
    "target_distance",
    "reached_goal",
    keys.TARGET_GOAL,
)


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
    head, tuples, held_out, gain_from = _new_head(tuples, goal_low, goal_high, cfg)
    head = head.to(device)
    tuples = tuples.to(device)
    optim = _adamw(list(head.module.named_parameters()), _residual_names(head), cfg)
    anchored = cfg.output == "separable" and cfg.anchor_weight > 0
    n = tuples.shape[0]
    # the columns a step reads, as plain tensors: indexing a TensorDict costs more than the
    # head's forward pass at these sizes
    columns = {k: tuples[k] for k in _STEP_KEYS}
    # a batch of every tuple (0, or at least as many as there are) is the exact gradient
    every = cfg.batch_size == 0 or cfg.batch_size >= n
    crossed = _crossed(columns) if every and anchored else None
    for step in tqdm(range(cfg.steps), desc="distance head", disable=None if progress else True):
        if crossed is not None:
            loss = _crossed_loss(head, crossed, cfg.anchor_weight)
        else:
            batch = columns
            if not every:
                index = torch.randint(n, (cfg.batch_size,), device=tuples.device)
                batch = {k: v[index] for k, v in columns.items()}
            if anchored:
                loss = anchored_loss(head, batch, cfg.anchor_weight)
            else:
                loss = distance_loss(head, batch)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if logger is not None and step % 100 == 0:
            logger.log_scalar("loss/distance", loss.item(), step=step)
    return _finished(head, tuples, held_out, cfg, gain_from, start, device)


def _crossed(columns: dict) -> dict | None:
    """The tuples as the cross product they are (:func:`build_tuples`): the distinct
    demonstrations (c, g*) and (g, g′) pairs, and d for each combination; ``None`` where the
    tuples are not every pair with every demonstration."""
    embedding, target = columns[keys.INSTRUCTION_EMBEDDING], columns[keys.TARGET_GOAL]
    asked, reached = columns[keys.GOAL], columns["reached_goal"]
    demos = torch.cat([embedding, target], -1).unique(dim=0)
    pairs = torch.cat([asked, reached], -1).unique(dim=0)
    if demos.shape[0] * pairs.shape[0] != embedding.shape[0]:
        return None
    e, g_star = demos.split([embedding.shape[-1], target.shape[-1]], -1)
    g, g_reached = pairs.split([asked.shape[-1], reached.shape[-1]], -1)
    d = torch.linalg.vector_norm(g_reached[:, None] - g_star[None], dim=-1, keepdim=True)
    return {"embedding": e, "target": g_star, "asked": g, "reached": g_reached, "d": d}


def _crossed_loss(head: DistanceHead, crossed: dict, anchor_weight: float) -> torch.Tensor:
    """:func:`anchored_loss` over every tuple at once: r(g) per pair, s(c) per demonstration,
    broadcast to the (pairs, demonstrations) grid (the anchors' mean over the grid is their
    mean over the pairs plus over the demonstrations, as over the tuples)."""
    net = head.module
    return anchored_terms(
        net._reached(crossed["asked"])[:, None],
        net._demonstrated(crossed["embedding"])[None],
        crossed["d"],
        crossed["reached"][:, None],
        crossed["target"][None],
        anchor_weight,
    )


def _padded(column: torch.Tensor, length: int) -> torch.Tensor:
    pad = column.new_zeros((length - column.shape[0], *column.shape[1:]))
    return torch.cat([column, pad])


class _FoldLoss(torch.nn.Module):
    """One head's training loss on plain tensors, for ``torch.func.functional_call`` over
    stacked weights (the loss reads the separable head's halves, not only its forward)."""

    def __init__(self, net: torch.nn.Module, anchor_weight: float):
        super().__init__()
        self.net, self.anchor_weight = net, anchor_weight

    def forward(self, embedding, goal, target_distance, reached_goal, target_goal):
        net = self.net
        if net.output != "separable" or self.anchor_weight <= 0:
            return (net(embedding, goal) - target_distance).pow(2).mean()
        return anchored_terms(
            net._reached(goal),
            net._demonstrated(embedding),
            target_distance,
            reached_goal,
            target_goal,
            self.anchor_weight,
        )


def train_distance_heads(
    tuple_sets: list[TensorDict],
    goal_low: torch.Tensor,
    goal_high: torch.Tensor,
    cfg: DistanceConfig,
    *,
    device: torch.device | str = "cpu",
) -> list[DistanceResult]:
    """One head per tuple set, trained together: each has its own initial weights, scaling,
    held-out calibration pairs and batches, as :func:`train_distance_head` gives it, and all
    take their ``cfg.steps`` AdamW steps as one update of their stacked weights
    (``torch.func``: ``stack_module_state``, ``functional_call`` under ``vmap``), which costs
    far less than one fit after another where one fit's step is mostly overhead. A step's batch
    is the same size in every set (the smallest set's size where a set holds fewer tuples than
    ``cfg.batch_size``). Every set's embeddings must have one width."""
    start = time.perf_counter()
    if len(tuple_sets) == 1:
        return [train_distance_head(tuple_sets[0], goal_low, goal_high, cfg, progress=False)]
    heads, train_sets, held, gain_froms = zip(
        *(_new_head(t, goal_low, goal_high, cfg) for t in tuple_sets), strict=True
    )
    nets = [h.module.to(device) for h in heads]
    params, buffers = torch.func.stack_module_state(nets)
    loss_module = _FoldLoss(copy.deepcopy(nets[0]).to("meta"), cfg.anchor_weight)
    named = [(k, params[k]) for k in params]
    optim = _adamw(named, _residual_names(heads[0]), cfg)
    sizes = torch.tensor([t.shape[0] for t in train_sets], device=device)
    width = int(sizes.max())
    # each set's columns padded to the largest set's length; a set draws only its own rows
    columns = [
        torch.stack([_padded(t[k], width) for t in train_sets]).to(device) for k in _STEP_KEYS
    ]
    # batch_size 0 (every tuple): each step draws as many rows as the smallest set holds
    batch = min(cfg.batch_size, int(sizes.min())) or int(sizes.min())
    folds = torch.arange(len(nets), device=device)[:, None]

    def fold_loss(p, b, *cols):
        state = {**{f"net.{k}": v for k, v in p.items()}, **{f"net.{k}": v for k, v in b.items()}}
        return torch.func.functional_call(loss_module, state, cols)

    losses = torch.func.vmap(fold_loss)
    for _ in range(cfg.steps):
        rows = (torch.rand(len(nets), batch, device=device) * sizes[:, None]).long()
        loss = losses(params, buffers, *(c[folds, rows] for c in columns)).sum()
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
    results = []
    with torch.no_grad():
        for i, head in enumerate(heads):
            for k, p in head.module.named_parameters():
                p.copy_(params[k][i])
    for head, t, h, why in zip(heads, train_sets, held, gain_froms, strict=True):
        results.append(_finished(head, t.to(device), h, cfg, why, start, device))
    return results


def _stacked_layers(mlp: torch.nn.Module) -> list:
    """``mlp``'s layers in order, ``("linear", name)`` or ``("relu", name)``, for
    :func:`_run_stacked` (whose weights are every set's copy of that layer's, stacked)."""
    layers = []
    for name, module in mlp.named_children():
        if isinstance(module, torch.nn.Linear):
            layers.append(("linear", name))
        elif isinstance(module, torch.nn.ReLU):
            layers.append(("relu", name))
        else:
            raise TypeError(f"an instruction half of {type(module).__name__} layers")
    return layers


def _run_stacked(x: torch.Tensor, layers: list, weights: dict, prefix: str) -> torch.Tensor:
    for kind, name in layers:
        if kind == "relu":
            x = torch.relu(x)
        else:
            w, b = weights[f"{prefix}.{name}.weight"], weights[f"{prefix}.{name}.bias"]
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
    return x


def retrain_instruction_halves(
    head: DistanceHead,
    tuple_sets: list[TensorDict],
    cfg: DistanceConfig,
    *,
    device: torch.device | str = "cpu",
) -> list[DistanceHead]:
    """For each tuple set, a copy of the separable ``head`` whose instruction half s(c) is
    trained afresh on that set (its own scaling, ridge start and ``cfg.fold_steps`` AdamW steps of
    the anchored Eq. 2 loss) while its goal half r(g), the policy's offsets, stays ``head``'s.

    This is the leave-one-out's fit: what an unseen instruction tests is how s(c) carries over
    from the others, and r(g) is learned from the (g, g′) pairs that every set shares. With r
    fixed, r(g) is computed once for every pair and s(c) once per distinct demonstration a
    step, every set's s(c) as one batched matrix product over stacked weights, and each step
    is the exact gradient over the set's whole (demonstrations, pairs) grid: all sets train
    together in ``cfg.fold_steps`` steps for less than one full fit costs. Every set must hold
    the same number of demonstrations, crossed with the same pairs.
    """
    net = head.module
    if net.output != "separable":
        raise ValueError("only a separable head has an instruction half to retrain")
    heads, demos = [], []
    for tuples in tuple_sets:
        fresh, *_ = _new_head(tuples, net.goal_low, net.goal_high, cfg)
        # the goal half, and its calibrated gain, are the head's own
        fresh.module.reached.load_state_dict(net.reached.state_dict())
        fresh.module.reached_gain.copy_(net.reached_gain)
        heads.append(fresh.to(device))
        e = tuples[keys.INSTRUCTION_EMBEDDING]
        demos.append(torch.cat([e, tuples[keys.TARGET_GOAL]], -1).unique(dim=0))
    width = tuple_sets[0][keys.INSTRUCTION_EMBEDDING].shape[-1]
    demos = torch.stack(demos).to(device)  # (K, m, E + G)
    targets = demos[..., width:]
    nets = [h.module for h in heads]
    # each set's embeddings as its own head scales them
    scaled = torch.stack(
        [
            (d[:, :width] - n.embedding_center) / n.embedding_scale
            for d, n in zip(demos, nets, strict=True)
        ]
    )
    pairs = torch.cat([tuple_sets[0][keys.GOAL], tuple_sets[0]["reached_goal"]], -1).unique(dim=0)
    goal_dim = targets.shape[-1]
    with torch.no_grad():
        reached = net.to(device)._reached(pairs[:, :goal_dim].to(device))  # r(g), once per pair
    reached_goal = pairs[:, goal_dim:].to(device)

    trained = [k for k, _ in nets[0].named_parameters() if k.startswith("demonstrated")]
    weights = {
        k: torch.stack([n.get_parameter(k).detach() for n in nets]).requires_grad_()
        for k in trained
    }
    optim = _adamw(list(weights.items()), _residual_names(heads[0]), cfg)
    layers = _stacked_layers(nets[0].demonstrated)
    linear = net.instruction_path == "linear+mlp"
    center, half = net.goal_center.to(device), net.goal_half_width.to(device)

    # d of every (demonstration, pair) of each set: (K, m * pairs)
    d = torch.linalg.vector_norm(reached_goal - targets[:, :, None], dim=-1).flatten(1)
    for _ in range(cfg.fold_steps):
        out = _run_stacked(scaled, layers, weights, "demonstrated")
        if linear:
            w, b = weights["demonstrated_linear.weight"], weights["demonstrated_linear.bias"]
            out = out + torch.baddbmm(b.unsqueeze(1), scaled, w.transpose(1, 2))
        s = center + half * out  # (K, m, G): s(c) of each set's demonstrations
        pred = torch.linalg.vector_norm(reached - s[:, :, None], dim=-1).flatten(1)
        anchor = (s - targets).pow(2).sum(-1).mean(-1)
        loss = (pred - d).pow(2).mean(-1) + cfg.anchor_weight * anchor
        optim.zero_grad(set_to_none=True)
        loss.sum().backward()
        optim.step()
    with torch.no_grad():
        for i, n in enumerate(nets):
            for k in trained:
                n.get_parameter(k).copy_(weights[k][i])
    return heads
