"""Instruction sets drawn at random, not designed: the benchmarks' own generator.

A *code map* sends a goal to an instruction code. ``affine``: c = A·u + b with u the goal scaled
to [-1, 1]³, A a random (d × 3) matrix of random scale and b a random offset; ``smooth``: a
random two-layer tanh network of u (non-linear but smooth), tanh(curvature · W₁u + b₁) with W₁
standard normal: the larger ``curvature``, the further from affine (1.5 is the benchmark's
``smooth``; towards 0 the map flattens into an affine one). The same seed draws the same
random numbers at every curvature, so draws that differ only in it are paired. Demonstrations are placed uniformly
at random in the task's goal box. Nothing in the library or its recipes is tuned on these draws:
they exist only here, generated from the seed given.
"""

from __future__ import annotations

import torch

from torchrl_goalmap.data.instructions import NUMERIC, SYMBOLIC, InstructionSet
from torchrl_goalmap.envs import goal_box

SMOOTH_CURVATURE = 1.5


class CodeMap:
    def __init__(
        self,
        task: str,
        family: str,
        seed: int,
        code_dim: int = 4,
        curvature: float = SMOOTH_CURVATURE,
    ):
        g = torch.Generator().manual_seed(seed)
        self.task, self.family, self.code_dim = task, family, code_dim
        self.low, self.high = goal_box(task)
        self.g = g
        scale = torch.exp(torch.empty(()).uniform_(-1.0, 1.0, generator=g))
        if family == "affine":
            self.A = torch.randn(code_dim, 3, generator=g) * scale
            self.b = torch.randn(code_dim, generator=g) * 2.0
        elif family == "smooth":
            self.W1 = torch.randn(16, 3, generator=g) * curvature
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


# English sets: places on the task's 3-level grid (what the spatial-language prior reads),
# demonstrated in one phrasing each, tested in phrasings a user might write that the library's
# sentence generator (``make_english_sets.py``) and the prior's data never use: other sentence
# patterns, other words for the same relations, the axes in any order.
TRAIN_WORDS = {
    "x": {1: "far", -1: "near", 0: "in the middle"},
    "y": {1: "left", -1: "right", 0: "centered"},
    "z": {1: "high", -1: "low", 0: "at middle height"},
}
TRAIN_PATTERNS = ["move to the {p}", "go {p}", "reach {p}"]
TRAIN_JOINERS = [" ", ", "]
# Held-out splits: "dev" was looked at while the library's English was developed, "final"
# only by the benchmark's reported runs (its words were then read, so it is no longer blind).
HELD_OUT_WORDS = {
    "x": {
        1: ["toward the back", "at the back", "farthest out", "further away", "out deep"],
        -1: ["in front", "at the front", "closest to you", "by the base", "up close"],
        0: ["midway", "halfway along"],
    },
    "y": {
        1: ["to your left", "on the left side", "over to the left", "leftward", "left-hand"],
        -1: ["to your right", "on the right side", "over to the right", "rightward", "right-hand"],
        0: ["in the centre", "straight ahead", "dead centre"],
    },
    "z": {
        1: ["up", "upper", "elevated", "way up", "on top"],
        -1: ["down", "lower", "near the table", "down by the table", "at floor level"],
        0: ["medium height", "halfway up"],
    },
}
HELD_OUT_PATTERNS = [
    "{p} please",
    "can you reach {p}?",
    "aim for the spot {p}",
    "position yourself {p}",
    "I'd like you {p}",
    "now {p}",
    "head over {p}",
    "target {p}",
]
HELD_OUT_JOINERS = [" ", ", then ", " and ", "; "]
HELD_OUT_OUT_OF_DOMAIN = [
    "feed the cat",
    "what time is it",
    "paint the wall blue",
    "lorem ipsum dolor sit amet",
    "book a flight to Paris",
    "who won the game last night",
    "wash the dishes",
    "zzzz",
    "recite a poem",
    "how tall is Everest",
    "drive me to work",
    "print the report",
    "hello there",
    "buy milk",
    "translate this into German",
    "12345",
    "do my homework",
    "go to sleep",
    "water the plants",
    "show me the weather",
]
FINAL_WORDS = {
    "x": {
        1: ["in the distance", "all the way out", "at the far edge", "away from you", "out back"],
        -1: [
            "right in front",
            "close to yourself",
            "just in front",
            "in near range",
            "next to you",
        ],
        0: ["partway out", "mid-range"],
    },
    "y": {
        1: ["left of you", "on your left", "over on the left", "leftside", "left of centre"],
        -1: ["right of you", "on your right", "over on the right", "rightside", "right of centre"],
        0: ["on the centre line", "in the middle lane"],
    },
    "z": {
        1: ["upwards", "near the ceiling", "high above", "at the top level", "topmost"],
        -1: [
            "downwards",
            "almost touching the table",
            "low down",
            "bottommost",
            "at the lowest level",
        ],
        0: ["in mid-air", "at moderate height"],
    },
}
FINAL_PATTERNS = [
    "{p}, thanks",
    "would you go {p}",
    "move yourself {p}",
    "let's go {p}",
    "I need the gripper {p}",
    "drive the hand {p}",
    "pick the place {p}",
    "make your way {p}",
]
FINAL_JOINERS = [" ", " and then ", ", ", " plus "]
FINAL_OUT_OF_DOMAIN = [
    "make coffee",
    "what's your name",
    "open the window",
    "sing happy birthday",
    "random words here",
    "call a taxi",
    "read me the news",
    "qwerty",
    "find my keys",
    "clean the room",
    "how much is this",
    "tie my shoes",
    "?",
    "solve x squared",
    "learn french",
    "walk the dog",
    "fold the laundry",
    "good morning",
    "cook dinner",
    "play chess",
]
# A third split, "fresh", written apart from all work on the prior and kept out of it: the one
# measure of phrasings nobody wrote for the prior (it served only to turn a change down).
FRESH_WORDS = {
    "x": {
        1: [
            "well away from the robot",
            "over at the back",
            "at arm's length",
            "reaching far out",
            "at the back end",
        ],
        -1: [
            "near the robot's base",
            "tight to the robot",
            "right up close",
            "nearer to the robot",
            "just ahead of the base",
        ],
        0: ["at a moderate distance", "middle distance"],
    },
    "y": {
        1: [
            "toward the left",
            "at your left",
            "on the left flank",
            "over leftwards",
            "on the leftmost side",
        ],
        -1: [
            "toward the right",
            "at your right",
            "on the right flank",
            "over rightwards",
            "on the rightmost side",
        ],
        0: ["along the middle", "centred"],
    },
    "z": {
        1: ["lifted high", "way up high", "up in the air", "at the highest point", "high up"],
        -1: [
            "near the tabletop",
            "way down low",
            "at the lowest point",
            "down near the surface",
            "just over the table",
        ],
        0: ["at medium level", "at a medium height"],
    },
}
FRESH_PATTERNS = [
    "could you move {p}",
    "{p} now",
    "position the gripper {p}",
    "I'd like it {p}",
    "go ahead and move {p}",
    "send it {p}",
    "the target is {p}",
    "get over {p}",
]
FRESH_JOINERS = [" ", " and ", ", and ", ", also "]
FRESH_OUT_OF_DOMAIN = [
    "turn on the tv",
    "what's for lunch",
    "remind me at noon",
    "sweep the floor",
    "count to ten",
    "open the door",
    "text my brother",
    "is it sunny",
    "pet the dog",
    "abc",
    "take a nap",
    "fix the sink",
    "write an email",
    "dance",
    "find a recipe",
    "...",
    "mow the lawn",
    "check my email",
    "9876",
    "thank you",
]
SPLITS = {
    "dev": (HELD_OUT_WORDS, HELD_OUT_PATTERNS, HELD_OUT_JOINERS, HELD_OUT_OUT_OF_DOMAIN),
    "final": (FINAL_WORDS, FINAL_PATTERNS, FINAL_JOINERS, FINAL_OUT_OF_DOMAIN),
    "fresh": (FRESH_WORDS, FRESH_PATTERNS, FRESH_JOINERS, FRESH_OUT_OF_DOMAIN),
}
LEVEL_FRACTION = 2 / 3  # a level's place: centre ± 2/3 of the box's half width


class EnglishPlaces:
    """``n`` places drawn from the task's 3-level grid (a flat axis unsaid), each demonstrated
    by one phrasing of ``TRAIN_PATTERNS``; tests in held-out phrasings (``SPLITS``)."""

    def __init__(self, task: str, seed: int, n: int):
        import itertools
        import random

        self.rng = random.Random(seed)
        self.low, self.high = goal_box(task)
        axes = [
            (-1, 0, 1) if hi - lo > 1e-3 else (None,)
            for lo, hi in zip(self.low.tolist(), self.high.tolist(), strict=True)
        ]
        cells = list(itertools.product(*axes))
        self.places = self.rng.sample(cells, min(n, len(cells)))

    def goal(self, place) -> list[float]:
        c, half = (self.high + self.low) / 2, (self.high - self.low) / 2
        return [
            float(c[i] + (level or 0) * LEVEL_FRACTION * half[i]) for i, level in enumerate(place)
        ]

    def _sentence(self, place, patterns, joiners, words_of, omit_middle: float) -> str:
        said = []
        for axis, level in zip("xyz", place, strict=True):
            if level is None or (level == 0 and self.rng.random() < omit_middle):
                continue
            said.append(words_of(axis, level))
        self.rng.shuffle(said)
        return self.rng.choice(patterns).format(p=self.rng.choice(joiners).join(said))

    def demonstrations(self) -> list[dict]:
        return [
            {
                "instruction": self._sentence(
                    p,
                    TRAIN_PATTERNS,
                    TRAIN_JOINERS,
                    lambda a, lv: TRAIN_WORDS[a][lv],
                    omit_middle=0.0,
                ),
                "goal": self.goal(p),
            }
            for p in self.places
        ]

    def tests(self, per_place: int, split: str = "final") -> list[tuple[str, list[float]]]:
        """``per_place`` distinct held-out phrasings of each place, from ``split``'s words."""
        words, patterns, joiners, _ = SPLITS[split]
        rows = []
        for p in self.places:
            seen: set[str] = set()
            for _ in range(100):
                s = self._sentence(
                    p,
                    patterns,
                    joiners,
                    lambda a, lv: self.rng.choice(words[a][lv]),
                    omit_middle=0.5,
                )
                if s not in seen:
                    seen.add(s)
                    rows.append((s, self.goal(p)))
                if len(seen) == per_place:
                    break
        return rows
