"""Instruction sets drawn at random, not designed: the benchmarks' own generator.

A *code map* sends a goal to an instruction code. ``affine``: c = A·u + b with u the goal scaled
to [-1, 1]³, A a random (d × 3) matrix of random scale and b a random offset; ``smooth``: a
random two-layer tanh network of u (non-linear but smooth). Demonstrations are placed uniformly
at random in the task's goal box. Nothing in the library or its recipes is tuned on these draws:
they exist only here, generated from the seed given.
"""

from __future__ import annotations

import torch

from torchrl_goalmap.data.instructions import NUMERIC, SYMBOLIC, InstructionSet
from torchrl_goalmap.envs import goal_box


class CodeMap:
    def __init__(self, task: str, family: str, seed: int, code_dim: int = 4):
        g = torch.Generator().manual_seed(seed)
        self.task, self.family, self.code_dim = task, family, code_dim
        self.low, self.high = goal_box(task)
        self.g = g
        scale = torch.exp(torch.empty(()).uniform_(-1.0, 1.0, generator=g))
        if family == "affine":
            self.A = torch.randn(code_dim, 3, generator=g) * scale
            self.b = torch.randn(code_dim, generator=g) * 2.0
        elif family == "smooth":
            self.W1 = torch.randn(16, 3, generator=g) * 1.5
            self.b1 = torch.randn(16, generator=g)
            self.W2 = torch.randn(code_dim, 16, generator=g) * scale / 4**0.5
            self.b = torch.randn(code_dim, generator=g)
        else:
            raise ValueError(f"unknown code family {family!r}")

    def unit(self, goals: torch.Tensor) -> torch.Tensor:
        half = ((self.high - self.low) / 2).clamp_min(1e-6)
        return (goals - (self.high + self.low) / 2) / half

    def codes(self, goals: torch.Tensor) -> torch.Tensor:
        u = self.unit(goals)
        if self.family == "affine":
            return u @ self.A.T + self.b
        return torch.tanh(u @ self.W1.T + self.b1) @ self.W2.T + self.b

    def goals(self, n: int) -> torch.Tensor:
        """``n`` goals uniform in the goal box (a flat axis stays at its value)."""
        return self.low + (self.high - self.low) * torch.rand(n, 3, generator=self.g)

    def draw(self, n: int) -> InstructionSet:
        goals = self.goals(n)
        codes = self.codes(goals).float()
        return InstructionSet(NUMERIC, codes.tolist(), codes, goals.float())


class SymbolicPlaces:
    """``n`` symbols at random places of the goal box, each coordinate on one of the box's edges
    with probability ``edge``, else uniform; each symbol demonstrated once, ``noise`` metres of
    Gaussian noise on its place (kept in the box), and tested at its true place."""

    def __init__(self, task: str, seed: int, n: int, noise: float, edge: float = 1 / 3):
        g = torch.Generator().manual_seed(seed)
        low, high = goal_box(task)
        u = torch.rand(n, 3, generator=g)
        on_edge = torch.rand(n, 3, generator=g) < edge
        u = torch.where(on_edge, (torch.rand(n, 3, generator=g) < 0.5).float(), u)
        self.places = (low + (high - low) * u).float()
        noisy = self.places + noise * torch.randn(n, 3, generator=g)
        self.demonstrated = torch.max(torch.min(noisy, high), low).float()
        self.names = [f"place-{i}" for i in range(n)]

    def demonstrations(self) -> InstructionSet:
        codes = torch.arange(len(self.names)).unsqueeze(-1)
        return InstructionSet(
            SYMBOLIC, list(self.names), codes, self.demonstrated, tuple(self.names)
        )

    def tests(self, per_symbol: int) -> InstructionSet:
        names = [n for _ in range(per_symbol) for n in self.names]
        goals = self.places.repeat(per_symbol, 1)
        return self.demonstrations().subset(names, goals.tolist())
