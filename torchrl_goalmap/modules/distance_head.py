"""The distance head Dist(c, g) ≈ ‖g′ − g*‖ (paper Eq. 1): how far from the demonstrated goal g*
of instruction c the policy ends up when asked for goal g."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.errors import CheckpointError

OUTPUTS = ("separable", "norm", "softplus")
# How the separable head's s(c) reads the instruction: "linear+mlp" is an affine map of the
# embedding plus an MLP residual that starts at zero and is held small by weight decay, so the
# few demonstrations a user gives fit an affine instruction-to-goal map exactly and extrapolate
# it, while a non-linear map is still learned; "mlp" is the paper's plain MLP.
INSTRUCTION_PATHS = ("linear+mlp", "mlp")
# Ridge of the linear path's closed-form start, per demonstration: small against the unit RMS
# spread of the scaled embeddings, so a determined affine map is fitted exactly and an
# under-determined one (fewer demonstrations than code dimensions) takes the smallest map.
RIDGE = 1e-4
# The planner evaluates the head on B x N goals at once; past about 10^4 points the hidden
# activations fall out of cache and each point costs several times more
# (benchmarks/cem_search.py). So goals go through in chunks.
CHUNK_POINTS = 8192


class _DistanceNet(nn.Module):
    def __init__(self, embedding_dim, goal_low, goal_high, num_cells, output, instruction_path):
        super().__init__()
        if output not in OUTPUTS:
            raise ValueError(f"distance head output {output!r}; valid: {', '.join(OUTPUTS)}")
        if instruction_path not in INSTRUCTION_PATHS:
            raise ValueError(
                f"distance head instruction_path {instruction_path!r}; "
                f"valid: {', '.join(INSTRUCTION_PATHS)}"
            )
        self.output, self.instruction_path = output, instruction_path
        # Embeddings enter centred on the demonstrations' mean and divided by their RMS spread
        # (one scalar, so the geometry between codes is kept): a user's codes may be offset and
        # scaled arbitrarily. Set from the training embeddings by ``fit_embedding_scaling``.
        self.register_buffer("embedding_center", torch.zeros(embedding_dim))
        self.register_buffer("embedding_scale", torch.ones(()))
        # Goals enter as coordinates in [-1, 1] of the goal box: a fixed affine map, not learned.
        self.register_buffer("goal_center", (goal_high + goal_low) / 2)
        self.register_buffer("goal_half_width", ((goal_high - goal_low) / 2).clamp_min(1e-3))
        # the box as given, for saving the head (not in its state dict)
        self.register_buffer("goal_low", goal_low.clone(), persistent=False)
        self.register_buffer("goal_high", goal_high.clone(), persistent=False)
        n = goal_low.numel()
        if output == "separable":
            # Dist(c, g) = ‖reached(g) − demonstrated(c)‖: one MLP predicts where the policy gets
            # when asked for g (g′), one where instruction c wants it (g*); Eq. 1 verbatim.
            # reached_gain scales r's correction of the asked goal: 1 while training, then set
            # by ``calibrate_reached`` from pairs the head did not train on.
            self.register_buffer("reached_gain", torch.ones(()))
            self.reached = MLP(
                in_features=n, out_features=n, num_cells=list(num_cells), activation_class=nn.ReLU
            )
            self.demonstrated = MLP(
                in_features=embedding_dim,
                out_features=n,
                num_cells=list(num_cells),
                activation_class=nn.ReLU,
            )
            if instruction_path == "linear+mlp":
                self.demonstrated_linear = nn.Linear(embedding_dim, n)
                last = self.demonstrated[-1]
                nn.init.zeros_(last.weight)
                nn.init.zeros_(last.bias)
        else:
            self.mlp = MLP(
                in_features=embedding_dim + n,
                out_features=n if output == "norm" else 1,
                num_cells=list(num_cells),
                activation_class=nn.ReLU,
            )

    def _reached(self, goal: torch.Tensor) -> torch.Tensor:
        # a residual correction of the asked goal, in metres
        g = (goal - self.goal_center) / self.goal_half_width
        return goal + self.reached_gain * self.goal_half_width * self.reached(g)

    def _scaled(self, embedding: torch.Tensor) -> torch.Tensor:
        return (embedding - self.embedding_center) / self.embedding_scale

    def _demonstrated(self, embedding: torch.Tensor) -> torch.Tensor:
        c = self._scaled(embedding)
        out = self.demonstrated(c)
        if self.instruction_path == "linear+mlp":
            out = out + self.demonstrated_linear(c)
        return self.goal_center + self.goal_half_width * out

    def residual_parameters(self) -> list[nn.Parameter]:
        """The parameters weight decay holds small: the separable head's residual corrections —
        r(g)'s correction of the asked goal, and the MLP beside s(c)'s linear path."""
        if self.output != "separable":
            return []
        params = list(self.reached.parameters())
        if self.instruction_path == "linear+mlp":
            params += list(self.demonstrated.parameters())
        return params

    def forward(self, embedding: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        if self.output == "separable":
            diff = self._reached(goal) - self._demonstrated(embedding)
            return torch.linalg.vector_norm(diff, dim=-1, keepdim=True)
        g = (goal - self.goal_center) / self.goal_half_width
        return self._finish(self.mlp(torch.cat([self._scaled(embedding), g], -1)))

    def _finish(self, out: torch.Tensor) -> torch.Tensor:
        if self.output == "softplus":
            return nn.functional.softplus(out)
        # The norm of a learned goal-space vector: the head can learn v = g′(g) − g*(c), smooth
        # and nearly linear in g, whose norm is exactly the target of Eq. 1 and reaches 0 where
        # the policy would land on g* — even between the sparse (g, g′) samples.
        return torch.linalg.vector_norm(out, dim=-1, keepdim=True)

    def shared_cost_fn(self, embedding: torch.Tensor):
        """``goals (N, G) → Dist (B, N)``: one set of goals for every instruction, or ``None``.

        Only the separable head can share work across instructions: r(g) is computed once per
        goal and compared with every s(c), so a batch costs N + B MLP passes instead of N × B.
        The returned function also takes ``features=`` (:meth:`goal_features` of the goals,
        computed earlier) in place of the goals.
        """
        if self.output != "separable":
            return None
        target = self._demonstrated(embedding)  # (B, G)

        def cost(goals=None, *, features=None):
            reached = self._reached_chunked(goals) if features is None else features
            return torch.cdist(target.unsqueeze(0), reached.unsqueeze(0))[0]

        return cost

    def goal_features(self, goals: torch.Tensor) -> torch.Tensor:
        """r(g) of goals ``(N, G)``: the separable head's part of Dist that depends on the goal
        alone, which a planner may keep for goals it asks again (its seeded first generation)."""
        return self._reached_chunked(goals)

    def _reached_chunked(self, goals: torch.Tensor) -> torch.Tensor:
        flat = goals.reshape(-1, goals.shape[-1])
        return torch.cat([self._reached(c) for c in flat.split(CHUNK_POINTS)]).view_as(goals)

    def cost_fn(self, embedding: torch.Tensor):
        """``goals (B, N, G) → Dist (B, N, 1)`` for fixed embeddings ``(B, E)``.

        The same function as :meth:`forward`, with what does not depend on the goal (the
        embedding's share of the first layer, the goal scaling) computed once per plan.
        """
        if self.output == "separable":
            target = self._demonstrated(embedding).unsqueeze(1)  # (B, 1, G), once per plan
            return lambda goals: torch.linalg.vector_norm(
                self._reached_chunked(goals) - target, dim=-1, keepdim=True
            )
        first, *rest = self.mlp.children()
        embedding = self._scaled(embedding)
        e = embedding.shape[-1]
        w_goal = first.weight[:, e:] / self.goal_half_width
        pre = embedding @ first.weight[:, :e].T + first.bias - self.goal_center @ w_goal.T

        def rows(goals: torch.Tensor, pre: torch.Tensor) -> torch.Tensor:
            h = torch.baddbmm(pre.unsqueeze(1), goals, w_goal.T.expand(goals.shape[0], -1, -1))
            for layer in rest:
                h = layer(h)
            return self._finish(h)

        def cost(goals: torch.Tensor) -> torch.Tensor:
            step = max(1, CHUNK_POINTS // goals.shape[1])
            return torch.cat(
                [
                    rows(goals[i : i + step], pre[i : i + step])
                    for i in range(0, goals.shape[0], step)
                ]
            )

        return cost


def ridge_fit(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Ridge least squares ``y ≈ x @ weight + bias`` (``x`` ``(n, E)``, ``y`` ``(n, G)``), ridge
    ``RIDGE · n`` on the centred inputs, in float64: ``(weight (E, G), bias (G,))``. With fewer
    demonstrations than embedding dimensions the ridge picks the smallest map that fits them."""
    x, y = x.double(), y.double()
    x_mean, y_mean = x.mean(0), y.mean(0)
    xc = x - x_mean
    ridge = RIDGE * len(x) * torch.eye(x.shape[-1], dtype=x.dtype)
    weight = torch.linalg.solve(xc.T @ xc + ridge, xc.T @ (y - y_mean))
    return weight, y_mean - x_mean @ weight


class DistanceHead(TensorDictModule):
    """(``instruction_embedding``, ``goal``) → ``distance`` ≥ 0, shape ``(..., 1)``.

    Two fully connected hidden layers (width ``num_cells``), as in the paper.
    ``output="separable"`` (default): Dist = ‖r(g) − s(c)‖ with r(g) ≈ the goal reached when asked
    for g and s(c) ≈ the demonstrated goal of c (two MLPs; s(c) generalises across continuous
    codes); ``"norm"``: Dist is the norm of one MLP's goal-space vector over (c, g);
    ``"softplus"``: one MLP's scalar, made non-negative.

    Args:
        embedding_dim: size of the instruction embedding.
        goal_low, goal_high: the task's goal box (for input scaling).
        num_cells: hidden widths.
        output: the form of Dist, above.
        instruction_path: how a separable head's s(c) reads the embedding (``INSTRUCTION_PATHS``):
            ``"linear+mlp"`` (default) an affine map plus an MLP residual that starts at zero,
            ``"mlp"`` the MLP alone.
    """

    def __init__(
        self,
        embedding_dim: int,
        goal_low: torch.Tensor,
        goal_high: torch.Tensor,
        num_cells: Sequence[int] = (64, 64),
        output: str = "separable",
        instruction_path: str = "linear+mlp",
        in_keys: Sequence[NestedKey] = (keys.INSTRUCTION_EMBEDDING, keys.GOAL),
        out_keys: Sequence[NestedKey] = (keys.DISTANCE,),
    ):
        net = _DistanceNet(
            embedding_dim,
            torch.as_tensor(goal_low, dtype=torch.float32),
            torch.as_tensor(goal_high, dtype=torch.float32),
            num_cells,
            output,
            instruction_path,
        )
        super().__init__(net, in_keys=list(in_keys), out_keys=list(out_keys))
        self.embedding_dim, self.output = embedding_dim, output
        self.instruction_path = instruction_path
        self.num_cells = list(num_cells)

    @torch.no_grad()
    def fit_demonstrations(self, embeddings: torch.Tensor, goals: torch.Tensor) -> None:
        """Fits what can be fitted in closed form from the demonstrations (embeddings ``(n, E)``,
        goals g* ``(n, G)``) before gradient training: the embedding scaling (their mean, and
        their RMS spread about it, 1 where they do not spread) and, on a ``"linear+mlp"`` path,
        the linear map as the ridge least-squares fit from embedding to g* — so the head starts
        where the simplest regressor on the same demonstrations ends."""
        net = self.module
        center = embeddings.mean(0)
        spread = (embeddings - center).pow(2).sum(-1).mean().sqrt()
        net.embedding_center.copy_(center)
        net.embedding_scale.copy_(torch.where(spread > 1e-6, spread, 1.0))
        if not hasattr(net, "demonstrated_linear"):
            return
        weight, bias = ridge_fit(
            net._scaled(embeddings), (goals - net.goal_center) / net.goal_half_width
        )
        net.demonstrated_linear.weight.copy_(weight.T)
        net.demonstrated_linear.bias.copy_(bias)

    @torch.no_grad()
    def calibrate_reached(self, asked: torch.Tensor, reached: torch.Tensor) -> float:
        """Sets the gain of r(g)'s correction from (g, g′) pairs the head did not train on: the
        least-squares ``a`` of ``g′ − g ≈ a · (r(g) − g)``, clipped to [0, 1], and returns it.

        A policy's offsets from its asked goals are partly systematic (where r can predict them,
        a ≈ 1) and partly noise of the episode (object starts, contacts), which a correction
        fitted to a thousand pairs only imitates: there a ≈ 0 and the planner asks for the goal
        it wants instead of chasing that noise."""
        net = self.module
        net.reached_gain.fill_(1.0)
        correction = net._reached(asked) - asked
        power = correction.pow(2).sum()
        gain = ((reached - asked) * correction).sum() / power if power > 0 else torch.zeros(())
        net.reached_gain.copy_(gain.clamp(0.0, 1.0))
        return net.reached_gain.item()

    def residual_parameters(self) -> list[nn.Parameter]:
        """A separable head's residual corrections (what ``distance.residual_weight_decay``
        applies to): r(g)'s MLP and, on a ``"linear+mlp"`` path, the MLP beside s(c)'s linear
        map; empty for the other outputs."""
        return self.module.residual_parameters()

    @property
    def goal_low(self) -> torch.Tensor:
        return self.module.goal_low

    @property
    def goal_high(self) -> torch.Tensor:
        return self.module.goal_high

    def distance(self, embedding: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Dist(c, g) on plain tensors (the planner's inner loop skips tensordict overhead)."""
        return self.module(embedding, goal)

    def cost_fn(self, embedding: torch.Tensor):
        """A fast ``goals (B, N, G) → Dist (B, N, 1)`` for fixed embeddings ``(B, E)``."""
        return self.module.cost_fn(embedding)

    def shared_cost_fn(self, embedding: torch.Tensor):
        """``goals (N, G) → Dist (B, N)`` with goals shared by all instructions, or ``None``."""
        return self.module.shared_cost_fn(embedding)

    @property
    def goal_features(self):
        """The separable head's r(g) (:meth:`DistanceHead.goal_features`), or ``None``."""
        return self.module.goal_features if self.module.output == "separable" else None


def save_distance_head(head: DistanceHead, path, *, task: str) -> None:
    """The head's weights with what rebuilding it needs (sizes, output form, goal box)."""
    checkpoint.save(
        {
            "format": checkpoint.DISTANCE_FORMAT,
            "task": task,
            "embedding_dim": head.embedding_dim,
            "num_cells": head.num_cells,
            "output": head.output,
            "instruction_path": head.instruction_path,
            "goal_low": head.goal_low,
            "goal_high": head.goal_high,
            "state_dict": head.state_dict(),
        },
        path,
    )


def load_distance_head(path, embedding_dim: int) -> DistanceHead:
    """Rebuilds a head saved by :func:`save_distance_head` for embeddings of ``embedding_dim``."""
    state = checkpoint.load(path, checkpoint.DISTANCE_FORMAT)
    if state["embedding_dim"] != embedding_dim:
        raise CheckpointError(
            f"distance head {str(path)!r} expects embeddings of size {state['embedding_dim']}; "
            f"this instruction set gives {embedding_dim}"
        )
    head = DistanceHead(
        state["embedding_dim"],
        state["goal_low"],
        state["goal_high"],
        state["num_cells"],
        state["output"],
        state["instruction_path"],
    )
    try:
        head.load_state_dict(state["state_dict"])
    except RuntimeError as err:
        raise CheckpointError(f"distance head {str(path)!r}: {str(err).splitlines()[0]}") from None
    return head
