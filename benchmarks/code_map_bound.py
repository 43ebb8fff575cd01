"""How well can *any* regressor place the unseen goals of a random code map from the same k
demonstrations? The ceiling that ``instruction_sets.py``'s pipeline is measured against.

    python benchmarks/code_map_bound.py --tasks FetchReach-v4 FetchPush-v4 --family smooth --k 8

On exactly the draws of ``instruction_sets.py`` (same seeds, demonstrations and unseen codes),
each regressor is fitted to the k (code, goal) demonstrations and scored by the share of unseen
goals it places within the success radius (5 cm), median and worst over draws:

- ``ridge``: code → goal, ridge least squares (the reference column of ``instruction_sets.py``);
- ``kernel_ridge``: code → goal, an RBF kernel ridge (length scale the median distance);
- ``forward_kernel_ridge``: goal → code (affine plus RBF kernel ridge over the scaled goal),
  inverted by search over the goal box: the goal whose predicted code is nearest;
- ``family_fit``: the generator's own form (a 16-unit tanh network of the scaled goal), fitted
  goal → code from the k demonstrations (best of ``--restarts``) and inverted by search — what a
  learner that knew the family could do;
- ``hidden_layer_known``: the generator's hidden layer handed over exactly, only its output
  layer fitted (least squares), inverted by search — more than any user's learner knows.

Nothing here is used by the library; it says whether a floor on the pipeline is reachable from
the data at all. Writes benchmarks/results/code_map_bound.json and .png.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import types
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS, write_result
from _instruction_sets import SMOOTH_CURVATURE, CodeMap
from instruction_sets import SUCCESS_RADIUS_M, draw, draw_seed, regressor

from torchrl_goalmap.envs import goal_box
from torchrl_goalmap.modules.distance_head import ridge_fit

METHODS = ("ridge", "kernel_ridge", "forward_kernel_ridge", "family_fit", "hidden_layer_known")
SEARCH_CANDIDATES = 20_000


def _rbf(a: torch.Tensor, b: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return torch.exp(-torch.cdist(a, b).pow(2) / (2 * scale**2))


def _length_scale(x: torch.Tensor) -> torch.Tensor:
    d = torch.cdist(x, x)
    return d[d > 0].median() if (d > 0).any() else torch.ones((), dtype=x.dtype)


def _kernel_ridge(x: torch.Tensor, y: torch.Tensor, ridge: float = 1e-3):
    """``f(x')``: affine ridge fit plus an RBF kernel ridge on its residuals (float64)."""
    x, y = x.double(), y.double()
    weight, bias = ridge_fit(x, y)
    scale = _length_scale(x)
    alpha = torch.linalg.solve(
        _rbf(x, x, scale) + ridge * torch.eye(len(x), dtype=x.dtype), y - (x @ weight + bias)
    )
    return lambda q: q.double() @ weight + bias + _rbf(q.double(), x, scale) @ alpha


class _Box:
    """The task's goal box and its unit cube (a flat axis stays at its value)."""

    def __init__(self, task: str, seed: int):
        self.low, self.high = goal_box(task)
        self.mid, self.half = (self.high + self.low) / 2, ((self.high - self.low) / 2)
        flat = self.half < 1e-6
        gen = torch.Generator().manual_seed(seed)
        self.candidates = torch.rand(SEARCH_CANDIDATES, 3, generator=gen) * 2 - 1
        self.candidates[:, flat] = 0.0
        self.half = self.half.clamp_min(1e-6)

    def unit(self, goals: torch.Tensor) -> torch.Tensor:
        return (goals - self.mid) / self.half

    def invert(self, forward, codes: torch.Tensor, spread: torch.Tensor) -> torch.Tensor:
        """For each code, the candidate goal whose predicted code is nearest (each code number
        scaled by its spread over the demonstrations, so that none dominates)."""
        with torch.no_grad():
            predicted = forward(self.candidates).double()
        best = torch.cdist(codes.double() / spread, predicted / spread).argmin(1)
        return self.mid + self.candidates[best] * self.half


def _family_fit(u: torch.Tensor, codes: torch.Tensor, restarts: int, steps: int, seed: int):
    best, best_loss = None, float("inf")
    for r in range(restarts):
        torch.manual_seed(seed * 1000 + r)
        net = torch.nn.Sequential(
            torch.nn.Linear(3, 16), torch.nn.Tanh(), torch.nn.Linear(16, codes.shape[1])
        )
        with torch.no_grad():  # the generator's first-layer scale
            net[0].weight.copy_(torch.randn(16, 3) * SMOOTH_CURVATURE)
        optim = torch.optim.Adam(net.parameters(), lr=1e-2, weight_decay=1e-3)
        for _ in range(steps):
            loss = (net(u) - codes).pow(2).mean()
            optim.zero_grad()
            loss.backward()
            optim.step()
        if loss.item() < best_loss:
            best, best_loss = net, loss.item()
    return best


def bound(task: str, family: str, seed: int, k: int, test: int, restarts: int, steps: int):
    recipe = types.SimpleNamespace(env=types.SimpleNamespace(task=task))
    demos, tests, _ = draw(recipe, family, seed, k, test, 0.0, None, "final")
    box = _Box(task, seed)

    def within(predicted: torch.Tensor) -> float:
        error = (predicted.float() - tests.goals).norm(dim=-1)
        return (error <= SUCCESS_RADIUS_M).float().mean().item()

    x, goals, codes = demos.codes.double(), demos.goals.double(), demos.codes.float()
    mean = x.mean(0)
    spread = x.std(0).clamp_min(1e-6) if k > 1 else torch.ones(x.shape[1], dtype=x.dtype)
    to_goal = _kernel_ridge((x - mean) / spread, goals)
    kernel = to_goal((tests.codes.double() - mean) / spread).float()
    u = box.unit(demos.goals)
    out = {
        "ridge": regressor(task, demos, tests)["within_success_radius"],
        "kernel_ridge": within(torch.max(torch.min(kernel, box.high), box.low)),
        "forward_kernel_ridge": within(box.invert(_kernel_ridge(u, codes), tests.codes, spread)),
    }
    net = _family_fit(u, codes, restarts, steps, seed)
    out["family_fit"] = within(box.invert(net, tests.codes, spread))
    if family == "smooth":
        truth = CodeMap(task, family, draw_seed(family, seed), code_dim=demos.embedding_dim)

        def hidden(units: torch.Tensor) -> torch.Tensor:
            h = torch.tanh(units @ truth.W1.T + truth.b1)
            return torch.cat([h, torch.ones(len(h), 1)], 1).double()

        w = torch.linalg.lstsq(hidden(u), x, driver="gelsd").solution
        out["hidden_layer_known"] = within(box.invert(lambda q: hidden(q) @ w, tests.codes, spread))
    return out


def summarise(runs: dict) -> dict:
    summary = {}
    for name in sorted({key.rsplit("/", 1)[0] for key in runs}):
        rows = [r for key, r in runs.items() if key.rsplit("/", 1)[0] == name]
        summary[name] = {
            m: {
                "median": statistics.median(r[m] for r in rows),
                "worst": min(r[m] for r in rows),
            }
            for m in METHODS
            if all(m in r for r in rows)
        } | {"seeds": len(rows)}
    return summary


def plot(summary: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    names = list(summary)
    width = 0.8 / len(METHODS)
    for i, m in enumerate(METHODS):
        xs = [j + i * width for j, n in enumerate(names) if m in summary[n]]
        ys = [summary[n][m]["median"] for n in names if m in summary[n]]
        ax.bar(xs, ys, width, label=m)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(names))], names, fontsize=8)
    ax.set_ylabel(f"unseen goals within {SUCCESS_RADIUS_M * 100:.0f} cm (median)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["FetchReach-v4", "FetchPush-v4"])
    p.add_argument("--family", choices=("affine", "smooth"), default="smooth")
    p.add_argument("--k", type=int, default=8)
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--test", type=int, default=32, help="unseen codes per draw")
    p.add_argument("--restarts", type=int, default=20, help="family_fit's random restarts")
    p.add_argument("--steps", type=int, default=1500, help="family_fit's Adam steps")
    p.add_argument("--out", type=Path, default=RESULTS / "code_map_bound.json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    runs = {}
    for task in a.tasks:
        for seed in range(a.seeds):
            key = f"{task}/{a.family}/{a.k}/{seed}"
            runs[key] = bound(task, a.family, seed, a.k, a.test, a.restarts, a.steps)
            print(key, {m: round(v, 3) for m, v in runs[key].items()}, flush=True)
    summary = summarise(runs)
    write_result(a.out, {"command": " ".join(sys.argv), "runs": runs, "summary": summary})
    plot(summary, a.out.with_suffix(".png"))
    for name, s in summary.items():
        print(name, {m: v for m, v in s.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
