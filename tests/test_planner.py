"""CEM over goals: finds the minimum of a known function, never leaves the goal box."""

import torch
from torch import nn

from torchrl_goalmap.modules.planner import CEMGoalPlanner

LOW, HIGH = torch.tensor([1.0, 0.5, 0.4]), torch.tensor([1.3, 0.9, 0.7])


class KnownDistance(nn.Module):
    """Dist(c, g) = ‖g − c‖: the minimum of instruction c is c itself. Records every query."""

    def __init__(self):
        super().__init__()
        self.queries = []

    def distance(self, embedding, goal):
        self.queries.append(goal.detach().clone())
        return (goal - embedding).norm(dim=-1, keepdim=True)


def _planner(head, **kw):
    # A head without shared_cost_fn plans every generation per instruction: the population of
    # a search that starts from a uniform look at the box.
    kw.setdefault("iterations", 20)
    kw.setdefault("population", 256)
    kw.setdefault("elites", 32)
    return CEMGoalPlanner(head, LOW, HIGH, time_budget_s=10.0, tolerance=1e-4, **kw)


def test_finds_the_minimum_of_a_known_function():
    torch.manual_seed(0)
    targets = LOW + (HIGH - LOW) * torch.rand(64, 3)
    goal, dist = _planner(KnownDistance()).plan(targets)
    err = (goal - targets).norm(dim=-1)
    assert err.max() < 0.005, err.max()
    torch.testing.assert_close(dist.squeeze(-1), err)


def test_never_leaves_the_goal_box():
    torch.manual_seed(0)
    head = KnownDistance()
    outside = torch.tensor([[2.0, 0.0, 1.0], [0.0, 2.0, 0.0]])  # minima outside the box
    goal, _ = _planner(head).plan(outside)
    queried = torch.cat([q.reshape(-1, 3) for q in head.queries])
    assert torch.all(queried >= LOW) and torch.all(queried <= HIGH)
    # the constrained optimum is the box's nearest corner
    torch.testing.assert_close(
        goal, torch.maximum(torch.minimum(outside, HIGH), LOW), atol=5e-3, rtol=0
    )


def test_time_budget_stops_early_and_zero_means_none():
    planner = CEMGoalPlanner(
        KnownDistance(), LOW, HIGH, iterations=1000, time_budget_s=1e-9, tolerance=0.0
    )
    planner.plan(torch.zeros(1, 3))
    assert planner.last_iterations == 1
    planner = CEMGoalPlanner(
        KnownDistance(), LOW, HIGH, iterations=50, time_budget_s=0.0, tolerance=0.0
    )
    planner.plan(torch.zeros(1, 3))
    assert planner.last_iterations == 50


def test_tolerance_stops_early():
    planner = _planner(KnownDistance(), iterations=1000)
    planner.plan(torch.full((1, 3), 0.9))
    assert planner.last_iterations < 1000


class SharedKnownDistance(KnownDistance):
    """The same cost, with the shared-generation form a separable head offers; counts its calls."""

    def __init__(self):
        super().__init__()
        self.shared_calls = 0

    def shared_cost_fn(self, embedding):
        def cost(goals):
            self.shared_calls += 1
            return torch.cdist(embedding, goals)

        return cost


def test_shared_first_generation_serves_the_whole_batch():
    torch.manual_seed(0)
    targets = LOW + (HIGH - LOW) * torch.rand(64, 3)
    head = SharedKnownDistance()
    goal, dist = _planner(head, population=32, elites=8, first_population=2048).plan(targets)
    assert head.shared_calls == 1
    assert all(q.shape[:2] == (64, 32) for q in head.queries), (
        "later generations are per instruction"
    )
    assert (goal - targets).norm(dim=-1).max() < 0.005


def test_real_separable_head_shared_cost_matches_its_cost():
    from torchrl_goalmap.modules.distance_head import DistanceHead

    torch.manual_seed(0)
    head = DistanceHead(5, LOW, HIGH, output="separable")
    emb, goals = torch.randn(4, 5), LOW + (HIGH - LOW) * torch.rand(7, 3)
    shared = head.shared_cost_fn(emb)(goals)
    per = head.cost_fn(emb)(goals.expand(4, -1, -1)).squeeze(-1)
    torch.testing.assert_close(shared, per, atol=1e-5, rtol=1e-5)
    assert DistanceHead(5, LOW, HIGH, output="norm").shared_cost_fn(emb) is None


class BumpyDistance(KnownDistance):
    """‖g − c‖ plus ripples a few millimetres deep: a search whose result depends on its draws."""

    def distance(self, embedding, goal):
        return super().distance(embedding, goal) + 0.003 * torch.sin(400 * goal).sum(
            -1, keepdim=True
        )


def test_a_seeded_plan_depends_on_its_instruction_alone():
    """With a seed, an instruction's plan is the same in a batch of one and in a batch of many,
    and whatever drew from torch's global generator before: ``follow`` and ``evaluate`` agree."""
    torch.manual_seed(0)
    targets = LOW + (HIGH - LOW) * torch.rand(16, 3)
    for head in (BumpyDistance(), SharedKnownDistance()):
        planner = _planner(head, population=32, elites=8, iterations=8, seed=7)
        together, dist = planner.plan(targets)
        for i in (0, 5, 15):
            torch.manual_seed(100 + i)  # another history of the global generator
            alone, alone_dist = planner.plan(targets[i : i + 1])
            torch.testing.assert_close(alone[0], together[i], atol=1e-6, rtol=0)
            torch.testing.assert_close(alone_dist[0], dist[i], atol=1e-6, rtol=0)
        assert not torch.equal(planner.plan(targets)[0], _planner(head, seed=8).plan(targets)[0])


def test_an_instruction_stops_on_its_own_tolerance():
    """One instruction converges at once (its minimum is a box corner), the others go on; the
    converged one keeps its goal, so its plan is what it was planned alone."""
    head = KnownDistance()
    planner = _planner(head, population=64, elites=8, iterations=30, seed=0)
    corner = torch.tensor([[5.0, 5.0, 5.0]])  # clipped onto HIGH: the elites collapse early
    inner = (LOW + HIGH) / 2 + torch.tensor([[0.01, -0.02, 0.03]])
    alone, _ = planner.plan(corner)
    stopped = planner.last_iterations
    both, _ = planner.plan(torch.cat([corner, inner]))
    assert planner.last_iterations > stopped, "the inner instruction searched on"
    torch.testing.assert_close(both[0], alone[0], atol=1e-6, rtol=0)


def test_the_kept_first_generation_plans_as_one_computed_afresh():
    """The seeded first generation's r(g) is computed once and kept while the head's weights
    are unchanged; a weight changed in place makes it computed again."""
    from torchrl_goalmap.modules.distance_head import DistanceHead

    torch.manual_seed(0)
    head, emb = DistanceHead(5, LOW, HIGH, output="separable"), torch.randn(3, 5)
    calls = []
    features = head.module.goal_features
    head.module.goal_features = lambda goals: calls.append(len(goals)) or features(goals)
    planner = _planner(head, seed=7, first_population=512)
    first = planner.plan(emb)
    again = planner.plan(emb[:1])
    assert calls == [512], "the second plan reuses the first generation's r(g)"
    torch.testing.assert_close(again[0][0], first[0][0], atol=1e-6, rtol=0)
    with torch.no_grad():
        next(head.parameters()).add_(0.05)
    changed = planner.plan(emb)
    assert calls == [512, 512]
    fresh = _planner(head, seed=7, first_population=512).plan(emb)
    assert torch.equal(changed[0], fresh[0]) and torch.equal(changed[1], fresh[1])
