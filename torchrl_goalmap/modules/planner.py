"""CEM over the goal space: ĝ = argmin_g Dist(c, g) inside the task's goal box.

``torchrl.modules.CEMPlanner`` plans *actions* through an env model; what is searched here is a
goal, one per instruction, with the distance head as the cost. Batched over instructions.
"""

from __future__ import annotations

import time

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_goalmap import keys
from torchrl_goalmap.config import PlannerConfig
from torchrl_goalmap.modules.distance_head import DistanceHead


class CEMGoalPlanner(TensorDictModuleBase):
    """``instruction_embedding`` → ``goal`` (and its predicted ``distance``), once per episode.

    Cross-entropy method: sample ``population`` goals per instruction from a Gaussian clipped to
    the goal box (the first generation uniform over the box; with ``first_population`` and a head
    that can share work across instructions, one uniform generation of that size serves the whole
    batch), keep the ``elites`` with the lowest
    Dist(c, g), refit mean and std, repeat for ``iterations`` or until every instruction's std is
    below ``tolerance`` (an instruction stops there, the others go on) or ``time_budget_s`` (T_S)
    has passed. Returns the best goal seen.

    With ``is_init`` in the input (``InitTracker``), it plans only for batch entries whose
    episode just started and repeats its plan on later steps; without it, it plans every call.

    Args:
        distance_head: the cost, Dist(c, g).
        goal_low, goal_high: the goal box; no sample ever leaves it.
        population, elites, iterations, time_budget_s, tolerance: CEM settings.
        first_population: size of a first generation shared by every instruction of a batch
            (used when the head has ``shared_cost_fn``; 0: per-instruction like the others).
        seed: the seed of the planner's own generator, drawn afresh for every plan: a plan is
            then a function of the instruction's embedding and the head, the same in a batch
            of one (``goalmap follow``) as in a batch of many (``goalmap evaluate``), whatever
            drew from torch's generator before. ``None``: draws from torch's global generator.
        refusal_threshold: a planned distance above it means the instruction is not understood
            (``understood=False``); ``None``: every instruction is understood. Where the
            encoder wrote ``instruction_known=False`` (an unfamiliar sentence) it is not
            understood either.
        in_keys: ``[instruction_embedding]`` by default (``is_init`` and ``instruction_known``
            read when present).
        out_keys: ``[goal, distance, understood]`` by default.
    """

    def __init__(
        self,
        distance_head: DistanceHead,
        goal_low: torch.Tensor,
        goal_high: torch.Tensor,
        *,
        population: int = 64,
        elites: int = 8,
        iterations: int = 10,
        time_budget_s: float = 0.0,
        tolerance: float = 1e-3,
        min_std: float = 0.0,
        first_population: int = 4096,
        refusal_threshold: float | None = None,
        seed: int | None = None,
        in_keys: tuple[NestedKey, ...] = (keys.INSTRUCTION_EMBEDDING,),
        out_keys: tuple[NestedKey, ...] = (keys.GOAL, keys.DISTANCE, keys.UNDERSTOOD),
        init_key: NestedKey = keys.IS_INIT,
        known_key: NestedKey = keys.INSTRUCTION_KNOWN,
    ):
        super().__init__()
        if not 0 < elites <= population:
            raise ValueError(f"elites={elites} must be in [1, population={population}]")
        self.distance_head = distance_head
        self.register_buffer("goal_low", torch.as_tensor(goal_low, dtype=torch.float32))
        self.register_buffer("goal_high", torch.as_tensor(goal_high, dtype=torch.float32))
        self.population, self.elites, self.iterations = population, elites, iterations
        self.time_budget_s, self.tolerance, self.min_std = time_budget_s, tolerance, min_std
        self.first_population = first_population
        self.refusal_threshold = refusal_threshold
        self.seed = seed
        self.in_keys, self.out_keys, self.init_key = list(in_keys), list(out_keys), init_key
        self.known_key = known_key
        self._plan: tuple[torch.Tensor, torch.Tensor] | None = None
        self._first_cache: tuple | None = None
        self.last_iterations = 0

    @torch.inference_mode()
    def plan(self, embedding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """CEM for a batch of embeddings ``(B, E)`` → goals ``(B, G)``, distances ``(B, 1)``, on
        the planner's device (the distance head's).

        Every instruction of the batch searches with the same standard draws (common random
        numbers) and stops on its own tolerance, so an instruction's plan does not depend on
        what else is planned beside it; with ``seed`` it is a function of the embedding and
        the head alone."""
        start = time.perf_counter()
        embedding = embedding.to(self.goal_low.device)
        b, n, k = embedding.shape[0], self.population, self.elites
        low, high = self.goal_low, self.goal_high
        draws = self._generator()
        cost = self._cost_fn(embedding)
        shared = getattr(self.distance_head, "shared_cost_fn", None)
        shared = shared(embedding) if shared is not None and self.first_population else None
        # Generation 0 is uniform over the box; the best goal so far is kept in every later
        # generation (elitism), so the best of the last generation is the best seen.
        first = self.first_population if shared is not None else n
        uniform = torch.rand(first, low.numel(), device=low.device, generator=draws)
        goals = low + (high - low) * uniform
        if shared is not None:  # (B, N0): r(g) once per goal, compared with every s(c)
            features = self._first_features(goals)
            dist = shared(goals) if features is None else shared(features=features)
        else:
            goals = goals.expand(b, -1, -1)
        searching = torch.ones(b, dtype=torch.bool, device=low.device)
        for it in range(self.iterations):
            if it > 0 or shared is None:
                dist = cost(goals).squeeze(-1)  # (B, N)
            elite_dist, elite_idx = dist.topk(k, dim=1, largest=False, sorted=True)
            elite = (
                goals[elite_idx]
                if goals.dim() == 2
                else goals.gather(1, elite_idx.unsqueeze(-1).expand(-1, -1, goals.shape[-1]))
            )
            self.last_iterations = it + 1
            std = elite.std(1)
            searching = searching & (std.amax(-1) >= self.tolerance)
            if (
                it + 1 == self.iterations
                or not searching.any()
                or 0 < self.time_budget_s < time.perf_counter() - start
            ):
                break
            noise = torch.randn(n, low.numel(), device=low.device, generator=draws)
            mean, std = elite.mean(1, keepdim=True), std.clamp_min(self.min_std).unsqueeze(1)
            goals = torch.clamp(mean + std * noise, low, high)
            # an instruction whose search has converged keeps its best goal: each generation
            # of it is that goal alone, whatever the others still search
            goals = torch.where(searching[:, None, None], goals, elite[:, :1])
            goals[:, 0] = elite[:, 0]
        return elite[:, 0].clone(), elite_dist[:, :1].clone()

    def _first_features(self, goals: torch.Tensor) -> torch.Tensor | None:
        """The head's r(g) of the shared first generation, kept between plans: with a seed that
        generation is the same every plan, so while the head's weights are unchanged (checked by
        their in-place version counters) its r(g) is too. ``None`` where the head has no
        ``goal_features`` or the plan is unseeded."""
        features_fn = getattr(self.distance_head, "goal_features", None)
        if features_fn is None or self.seed is None:
            return None
        tensors = [*self.distance_head.parameters(), *self.distance_head.buffers()]
        try:
            version = tuple((t.data_ptr(), t._version) for t in tensors)
        except RuntimeError:  # an inference tensor keeps no version: nothing to key a cache on
            return features_fn(goals)
        cached = self._first_cache
        if cached is None or cached[0] != version or not torch.equal(cached[1], goals):
            self._first_cache = cached = (version, goals, features_fn(goals))
        return cached[2]

    def _generator(self) -> torch.Generator | None:
        """A generator seeded with ``seed`` afresh for every plan; ``None`` (torch's global
        one) without a seed."""
        if self.seed is None:
            return None
        return torch.Generator(device=self.goal_low.device).manual_seed(self.seed)

    def _cost_fn(self, embedding: torch.Tensor):
        fast = getattr(self.distance_head, "cost_fn", None)
        if fast is not None:
            return fast(embedding)
        return lambda goals: self.distance_head.distance(
            embedding.unsqueeze(1).expand(-1, goals.shape[1], -1), goals
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        embedding = tensordict.get(self.in_keys[0])
        batch, out_device = embedding.shape[:-1], embedding.device
        # The search runs where the distance head is (the learner's device); the env's
        # tensordict keeps its own.
        flat = embedding.reshape(-1, embedding.shape[-1]).to(self.goal_low.device)
        is_init = tensordict.get(self.init_key, None)
        if is_init is None or self._plan is None or self._plan[0].shape[0] != flat.shape[0]:
            goal, dist = self.plan(flat)
        else:
            # Replan only where an episode starts; elsewhere keep the episode's goal.
            goal, dist = (t.clone() for t in self._plan)
            mask = is_init.reshape(-1).to(flat.device)
            if mask.any():
                goal[mask], dist[mask] = self.plan(flat[mask])
        self._plan = (goal, dist)
        tensordict.set(self.out_keys[0], goal.reshape(*batch, -1).to(out_device))
        dist = dist.reshape(*batch, 1).to(out_device)
        tensordict.set(self.out_keys[1], dist)
        threshold = float("inf") if self.refusal_threshold is None else self.refusal_threshold
        understood = dist <= threshold
        known = tensordict.get(self.known_key, None)
        if known is not None:
            understood = understood & known.reshape(understood.shape).bool()
        tensordict.set(self.out_keys[2], understood)
        return tensordict

    def reset_plan(self) -> None:
        """Forget the current plan: the next call plans for every entry."""
        self._plan = None


def make_planner(
    head: DistanceHead,
    cfg: PlannerConfig,
    goal_low: torch.Tensor,
    goal_high: torch.Tensor,
    threshold: float | None,
    seed: int | None = None,
) -> CEMGoalPlanner:
    """The planner of a recipe's ``planner`` section over ``head`` and the goal box, drawing
    from its own generator seeded with ``seed`` (``None``: torch's global one)."""
    return CEMGoalPlanner(
        head,
        goal_low,
        goal_high,
        population=cfg.population,
        elites=cfg.elites,
        first_population=cfg.first_population,
        iterations=cfg.iterations,
        time_budget_s=cfg.time_budget_s,
        tolerance=cfg.tolerance,
        refusal_threshold=threshold,
        seed=seed,
    ).to(next(head.parameters()).device)


def calibrate_refusal(
    planner: CEMGoalPlanner, embeddings: torch.Tensor, margin: float, floor: float
) -> float:
    """Threshold = ``margin`` × the largest planned distance over the demonstrations'
    ``embeddings``, at least ``floor``: every demonstrated instruction is understood, with room
    for unseen phrasings."""
    _, dist = planner.plan(embeddings)
    return max(floor, margin * dist.max().item())


def refusal_threshold(
    head: DistanceHead,
    cfg: PlannerConfig,
    goal_low: torch.Tensor,
    goal_high: torch.Tensor,
    embeddings: torch.Tensor,
    seed: int | None = None,
) -> float | None:
    """The threshold the ``planner`` section asks for: none, a fixed one, or calibrated on the
    demonstrations' ``embeddings`` (:func:`calibrate_refusal`, planning with ``seed``)."""
    if not cfg.refusal:
        return None
    if cfg.refusal_threshold > 0:
        return cfg.refusal_threshold
    planner = make_planner(head, cfg, goal_low, goal_high, None, seed)
    return calibrate_refusal(planner, embeddings, cfg.refusal_margin, cfg.refusal_floor)
