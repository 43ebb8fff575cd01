"""Writes the built-in English instruction sets (templated English with paraphrases).

    python benchmarks/make_english_sets.py

Places are a 3 × 3 (× 3) grid over each task's goal box: near / middle / far along x (away from
the robot), right / centre / left along y, low / middle / high along z (Reach and PickAndPlace;
Push and Slide goals lie on the table). The 8 (or 4) corner places are held out from the prior:

- ``english_prior.jsonl``: the *spatial-language prior*'s training set, FetchReach's box. The
  non-corner places, many phrasings each: the first five sentence templates with ``SYNONYMS``,
  then a broader pass from a random stream of its own (``EXTRA_*``: more words and patterns).
  The train and test files below come from the first stream only.
- ``<task>_english_train.jsonl``: the corners, one phrasing each (the first template, the first
  word of each synonym list) — the demonstrations ``goalmap adapt`` retrains the head from.
- ``<task>_english_test.jsonl``: the corners in unseen phrasings — sentence templates that appear
  nowhere else, with the words in any synonym — and out-of-domain lines (``goal: null``).

So a test sentence was never seen, its template was never seen and its place was never in the
prior's data; what carries over is the spatial vocabulary (``SYNONYMS``), which the prior learns.
Synonyms that appear in no training data are not claimed to work (see the README).
"""

from __future__ import annotations

import itertools
import json
import random
from pathlib import Path

DATA = Path(__file__).resolve().parent.parent / "torchrl_goalmap" / "assets" / "demonstrations"

TASKS = {
    "fetch_reach": "FetchReach-v4",
    "fetch_push": "FetchPush-v4",
    "fetch_pick_and_place": "FetchPickAndPlace-v4",
    "fetch_slide": "FetchSlide-v4",
}


def box_of(task: str):
    from torchrl_goalmap.envs import goal_box

    low, high = goal_box(task)
    return tuple(low.tolist()), tuple(high.tolist())


# level -1 / 0 / +1 of each axis; 0 may also go unsaid
SYNONYMS = {
    "x": {
        1: ["far", "far away", "at the far end", "away from the robot", "distant"],
        -1: ["near", "close", "close to the robot", "nearby", "toward the robot"],
        0: ["in the middle", "halfway out", "at mid distance"],
    },
    "y": {
        1: ["left", "on the left", "to the left side", "leftmost", "on the left-hand side"],
        -1: ["right", "on the right", "to the right side", "rightmost", "on the right-hand side"],
        0: ["centered", "in the center", "in line with the base"],
    },
    "z": {
        1: ["high", "up high", "raised", "at the top", "lifted up"],
        -1: ["low", "down low", "lowered", "at the bottom", "just above the table"],
        0: ["at middle height", "at half height", "at mid height"],
    },
}
PRIOR_TEMPLATES = [
    "move to the {x} {y} {z}",
    "go {x} and {y}, {z}",
    "reach {z}, {x}, {y}",
    "put the gripper {y} {x} {z}",
    "place your hand {x}, {y} and {z}",
]
# The prior's broader data: more words for the same relations and more sentence patterns, in a
# second pass of its own random stream (the bundled train and test files are unchanged). None of
# these is a phrasing that benchmarks/_instruction_sets.py holds out.
EXTRA_SYNONYMS = {
    "x": {
        1: ["in the back", "far back", "at the rear", "on the far side", "furthest", "remote"],
        -1: [
            "near me",
            "nearest",
            "in the foreground",
            "close in",
            "close by",
            "next to the robot",
        ],
        0: ["in between", "at medium distance", "neither near nor far"],
    },
    "y": {
        1: ["to the left", "on its left", "leftwards", "at the left edge", "on the lefthand side"],
        -1: [
            "to the right",
            "on its right",
            "rightwards",
            "at the right edge",
            "on the righthand side",
        ],
        0: ["at the center", "central", "centrally"],
    },
    "z": {
        1: ["upward", "above", "up top", "at the upper level", "aloft", "top"],
        -1: ["downward", "below", "down below", "at the lower level", "near the bottom", "beneath"],
        0: ["at mid level", "at medium altitude", "level with the middle"],
    },
}
EXTRA_TEMPLATES = [
    "{x} {y} {z} is where to go",
    "get to the {y} {z} {x}",
    "send the arm {z} {x} {y}",
    "I need it {x}, {z}, {y}",
    "over there: {y} {x} {z}",
    "try {z} {y} {x}",
    "go toward {x} {y} {z}",
    "the goal is {x}, {y}, {z}",
]
TEST_TEMPLATES = [
    "please go {z} {y} {x}",
    "the spot {x} {y} {z}",
    "bring the arm {y}, {x}, {z}",
    "could you head {x}, then {y}, {z}",
    "I want the hand {z} and {x} {y}",
]
OUT_OF_DOMAIN = [
    "bake a cake",
    "",
    "xyzzy",
    "sing me a song",
    "what is the capital of France",
    "asdf qwer zxcv",
    "open the fridge",
    "turn off the lights",
    "tell me a joke",
    "how are you today",
    "banana",
    "the quick brown fox jumps over the lazy dog",
    "delete all files",
    "order a pizza",
    "play some music",
    "qwertyuiop",
    "2 + 2",
    "will it rain tomorrow?",
    "call mom",
    "!!!",
]
LEVEL_FRACTION = 2 / 3  # places sit at centre ± 2/3 of the box's half width


def _tidy(s: str) -> str:
    words = [w for w in s.replace(",", " , ").split()]
    out = []
    for w in words:  # drop commas left dangling by an unsaid axis
        if w == "," and (not out or out[-1] == ","):
            continue
        out.append(w)
    while out and out[-1] in (",", "and", "then"):
        out.pop()
    return " ".join(out).replace(" ,", ",")


def goal_of(place, box) -> list[float]:
    low, high = box
    return [
        round((lo + hi) / 2 + (level or 0) * LEVEL_FRACTION * (hi - lo) / 2, 4)
        for level, lo, hi in zip(place, low, high, strict=True)
    ]


def phrase(
    place, template: str, rng: random.Random, synonyms=None, omit_middle=0.5, words_of=SYNONYMS
) -> str:
    words = {}
    for axis, level in zip("xyz", place, strict=True):
        if level is None:
            words[axis] = ""
            continue
        choices = words_of[axis][level] if synonyms is None else words_of[axis][level][:synonyms]
        words[axis] = "" if level == 0 and rng.random() < omit_middle else rng.choice(choices)
    return _tidy(template.format(**words))


def places_of(box):
    axes = [(-1, 0, 1) if hi - lo > 1e-3 else (None,) for lo, hi in zip(*box, strict=True)]
    return list(itertools.product(*axes))


def is_corner(place) -> bool:
    return all(level in (-1, 1) for level in place if level is not None)


def held_out_in(sentence: str) -> bool:
    """Whether two adjacent phrases happen to spell a held-out phrasing of the benchmark
    ("raised up" + "close to me" holds "up close"): such a sentence is left out of the prior."""
    from _instruction_sets import SPLITS

    return any(
        " " in held and held in sentence
        for words, *_ in SPLITS.values()
        for levels in words.values()
        for phrases in levels.values()
        for held in phrases
    )


def write(name: str, rows: list[dict]) -> None:
    with open(DATA / name, "w", encoding="utf-8") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
    print(f"{name}: {len(rows)} lines")


def extend_prior(prior, box, rng, templates, words_of, *, per_place: int, tries: int) -> None:
    """A broader pass over the prior's places: up to ``per_place`` new sentences each, from
    ``templates`` and ``words_of``, in ``rng``'s stream of its own; none spelling a held-out
    phrasing."""
    for place in places_of(box):
        if is_corner(place):
            continue
        seen = {row["instruction"] for row in prior}
        added = 0
        for _ in range(tries):
            s = phrase(place, rng.choice(templates), rng, words_of=words_of)
            if s and s not in seen and not held_out_in(s):
                seen.add(s)
                added += 1
                prior.append({"instruction": s, "goal": goal_of(place, box)})
            if added == per_place:
                break


def main() -> None:
    rng = random.Random(0)
    reach = box_of(TASKS["fetch_reach"])
    prior = []
    for place in places_of(reach):
        if is_corner(place):
            continue
        seen = set()
        for _ in range(400):
            s = phrase(place, rng.choice(PRIOR_TEMPLATES), rng)
            if s not in seen:
                seen.add(s)
                prior.append({"instruction": s, "goal": goal_of(place, reach)})
            if len(seen) == 60:
                break
    both = {a: {lv: SYNONYMS[a][lv] + EXTRA_SYNONYMS[a][lv] for lv in SYNONYMS[a]} for a in "xyz"}
    extend_prior(prior, reach, random.Random(1), EXTRA_TEMPLATES, both, per_place=60, tries=400)
    write("english_prior.jsonl", prior)
    for task, env_id in TASKS.items():
        box = box_of(env_id)
        corners = [p for p in places_of(box) if is_corner(p)]
        train = [
            {"instruction": phrase(p, PRIOR_TEMPLATES[0], rng, synonyms=1), "goal": goal_of(p, box)}
            for p in corners
        ]
        test, per_place = [], 12 if len(corners) == 8 else 24
        for p in corners:
            seen, added = {t["instruction"] for t in train}, 0
            for _ in range(400):
                s = phrase(p, rng.choice(TEST_TEMPLATES), rng)
                if s not in seen:
                    seen.add(s)
                    added += 1
                    test.append({"instruction": s, "goal": goal_of(p, box)})
                if added == per_place:
                    break
        test += [{"instruction": s, "goal": None} for s in OUT_OF_DOMAIN]
        write(f"{task}_english_train.jsonl", train)
        write(f"{task}_english_test.jsonl", test)


if __name__ == "__main__":
    main()
