"""Instruction sets: demonstrations files (c, g*) and the encoders that turn c into a vector.

A demonstrations file is JSON lines, one demonstration a line::

    {"instruction": "above the table's left corner", "goal": [1.25, 0.60, 0.55]}
    {"instruction": [0.3, -1.2], "goal": [1.40, 0.80, 0.50]}

Three encoders; which one follows from the file (numbers → numeric) or from the recipe
(``instructions.encoder``: strings are symbolic unless it says ``language``):

- **symbolic**: a vocabulary (one index per distinct string, in file order) and a one-hot encoder;
  an unknown string cannot be encoded.
- **numeric**: lists of numbers, all the same length, used as vectors as they are.
- **language**: English sentences; the encoder is the spatial-language prior over MiniLM phrase
  embeddings (:mod:`torchrl_goalmap.language`), so any sentence can be encoded, and one that is
  unlike every taught sentence is flagged unfamiliar (``instruction_known=False``).

One file holds one kind.
"""

from __future__ import annotations

import difflib
import functools
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_goalmap import keys
from torchrl_goalmap.assets import DEMOS_DIR
from torchrl_goalmap.envs import describe_task
from torchrl_goalmap.errors import CheckpointError, ConfigError, DemonstrationsError
from torchrl_goalmap.imports import is_import_path, resolve
from torchrl_goalmap.modules.language import (
    AXES,
    LEVELS,
    LanguageFeatures,
    SentenceEmbedder,
    SentenceLookup,
    load_prior,
)
from torchrl_goalmap.tasks import BUNDLED_DEMONSTRATIONS

SYMBOLIC, NUMERIC, LANGUAGE = "symbolic", "numeric", "language"
CUSTOM = "custom"  # a user's encoder (instructions.encoder: module:callable)
# how far beyond the task's goal box a demonstrated goal may lie where the task has no success
# radius; with one, the radius: a goal that close to the box is met by a goal inside it
GOAL_BOX_MARGIN = 0.05
DUPLICATE_TOLERANCE = 0.01  # between two goals of one instruction, where the task has no radius
MAX_DEMOS_BYTES = 16 << 20
ENCODERS = ("auto", SYMBOLIC, NUMERIC, LANGUAGE)


@dataclass
class InstructionSet:
    """Demonstrations (c, g*) read from one file.

    Attributes:
        kind: ``"symbolic"`` (strings, vocabulary-encoded), ``"numeric"`` (vectors) or
            ``"language"`` (English sentences).
        instructions: the raw instructions, one per demonstration, in file order.
        codes: what the env exposes as ``instruction``: int64 vocabulary indices of shape
            ``(n, 1)`` for symbolic and language sets, float32 vectors ``(n, d)`` for numeric ones.
        goals: the demonstrated goals g*, float32 ``(n, goal_dim)``.
        vocabulary: the distinct instructions (symbolic, language and custom sets).
        language: the sentence featuriser (language sets) or the user's encoder (custom sets:
            a callable from a list of instructions to a float tensor ``(batch, dim)``), shared
            by subsets.
    """

    kind: str
    instructions: list
    codes: torch.Tensor
    goals: torch.Tensor
    vocabulary: tuple[str, ...] = ()
    language: object = None

    def __len__(self) -> int:
        return len(self.instructions)

    @property
    def embedding_dim(self) -> int:
        if self.kind == LANGUAGE:
            return AXES * LEVELS
        if self.kind == CUSTOM:
            return self.custom_table.shape[-1]
        return len(self.vocabulary) if self.kind == SYMBOLIC else self.codes.shape[-1]

    def code_of(self, instruction) -> torch.Tensor:
        """The code of one raw instruction; an unknown string is an error naming the valid ones
        (a language set encodes the sentences of its vocabulary; :meth:`subset` makes a set of
        any sentences)."""
        if self.kind == LANGUAGE and not isinstance(instruction, str):
            raise DemonstrationsError(f"instruction {instruction!r} is not a sentence")
        if self.kind == CUSTOM:
            instruction = _hashable(instruction)
        if self.kind in (SYMBOLIC, LANGUAGE, CUSTOM):
            if instruction not in self.vocabulary:
                near = difflib.get_close_matches(str(instruction), map(str, self.vocabulary), 1)
                raise DemonstrationsError(
                    f"unknown instruction {instruction!r}"
                    + (f" (did you mean {near[0]!r}?)" if near else "")
                    + f"; known: {', '.join(map(repr, self.vocabulary))}"
                )
            return torch.tensor([self.vocabulary.index(instruction)], dtype=torch.int64)
        try:
            code = torch.as_tensor(instruction, dtype=torch.float32)
        except (TypeError, ValueError):
            raise DemonstrationsError(
                f"instruction {instruction!r} is not a vector of {self.codes.shape[-1]} numbers"
            ) from None
        if code.shape != self.codes.shape[1:]:
            raise DemonstrationsError(
                f"instruction {instruction!r} has shape {tuple(code.shape)}; this set's codes have "
                f"shape {tuple(self.codes.shape[1:])}"
            )
        return code

    def understands(self, instruction) -> bool:
        """Whether ``instruction`` can be encoded at all (a known string, any sentence for a
        language set, or a vector of the right size); whether it is *understood* is the
        planner's verdict."""
        if self.kind == LANGUAGE:
            return isinstance(instruction, str)
        if self.kind == CUSTOM:  # the user's encoder reads any instruction as typed
            return isinstance(instruction, (str, list, tuple))
        try:
            self.code_of(instruction)
        except DemonstrationsError:
            return False
        return True

    def subset(self, instructions: list, goals: list) -> InstructionSet:
        """Another list of (instruction, goal) encoded like this set: with its vocabulary
        (symbolic), or with a vocabulary of the given sentences and the same featuriser
        (language)."""
        vocabulary = self.vocabulary
        if self.kind == LANGUAGE:  # a non-sentence is left out here and refused by code_of
            vocabulary = tuple(dict.fromkeys(i for i in instructions if isinstance(i, str)))
        if self.kind == CUSTOM:  # the new instructions themselves, for the user's encoder
            vocabulary = tuple(dict.fromkeys(_hashable(i) for i in instructions))
        encoding = InstructionSet(self.kind, [], self.codes, self.goals, vocabulary, self.language)
        codes = torch.stack([encoding.code_of(i) for i in instructions])
        return InstructionSet(
            self.kind,
            list(instructions),
            codes,
            torch.tensor(goals, dtype=torch.float32),
            vocabulary,
            self.language,
        )

    @functools.cached_property
    def custom_table(self) -> torch.Tensor:
        """A custom set's embeddings: the user's encoder on its vocabulary, computed once."""
        return user_embeddings(self.language, self.vocabulary)

    def make_encoder(self) -> TensorDictModule:
        """``instruction`` → ``instruction_embedding`` for this set's kind (language sets also
        write ``instruction_known``)."""
        if self.kind == LANGUAGE:
            features, familiar = self.language(self.vocabulary)
            return TensorDictModule(
                SentenceLookup(features, familiar),
                in_keys=[keys.INSTRUCTION],
                out_keys=[keys.INSTRUCTION_EMBEDDING, keys.INSTRUCTION_KNOWN],
            )
        if self.kind == CUSTOM:
            return TensorDictModule(
                EmbeddingLookup(self.custom_table),
                in_keys=[keys.INSTRUCTION],
                out_keys=[keys.INSTRUCTION_EMBEDDING],
            )
        if self.kind == SYMBOLIC:
            return TensorDictModule(
                OneHotInstruction(len(self.vocabulary)),
                in_keys=[keys.INSTRUCTION],
                out_keys=[keys.INSTRUCTION_EMBEDDING],
            )
        return TensorDictModule(
            nn.Identity(), in_keys=[keys.INSTRUCTION], out_keys=[keys.INSTRUCTION_EMBEDDING]
        )


def _hashable(instruction):
    """An instruction as a vocabulary entry: a string, or a tuple of numbers."""
    return tuple(instruction) if isinstance(instruction, list) else instruction


def user_embeddings(encoder, instructions) -> torch.Tensor:
    """``encoder`` (``instructions.encoder``) on ``instructions`` as typed (lists of numbers
    as lists), checked: a float tensor ``(len(instructions), dim)``."""
    typed = [list(i) if isinstance(i, tuple) else i for i in instructions]
    name = getattr(encoder, "__qualname__", repr(encoder))
    try:
        out = encoder(typed)
    except Exception as err:  # noqa: BLE001 - a user's encoder: any failure is this one line
        raise ConfigError(
            f"recipe key 'instructions.encoder': {name} fails on {typed[:2]!r}...: "
            f"{type(err).__name__}: {err}"
        ) from None
    if not (isinstance(out, torch.Tensor) and out.is_floating_point() and out.ndim == 2):
        raise ConfigError(
            f"recipe key 'instructions.encoder': {name} returned "
            f"{type(out).__name__ if not isinstance(out, torch.Tensor) else (out.dtype, tuple(out.shape))}; "
            f"valid: a float tensor (batch, dim)"
        )
    if out.shape[0] != len(typed):
        raise ConfigError(
            f"recipe key 'instructions.encoder': {name} returned {out.shape[0]} rows for "
            f"{len(typed)} instructions"
        )
    return out.detach().float()


class EmbeddingLookup(nn.Module):
    """Index ``(..., 1)`` into a fixed table of embeddings: the user encoder's output for the
    set's instructions, computed once when the encoder module is built (the env carries an
    instruction as its index: tensordicts hold tensors)."""

    def __init__(self, table: torch.Tensor):
        super().__init__()
        self.register_buffer("table", table)

    def forward(self, index: torch.Tensor) -> torch.Tensor:
        return self.table[index.squeeze(-1).long()]


class OneHotInstruction(nn.Module):
    """Vocabulary index ``(..., 1)`` int64 → one-hot float32 ``(..., vocabulary_size)``."""

    def __init__(self, vocabulary_size: int):
        super().__init__()
        self.vocabulary_size = vocabulary_size

    def forward(self, index: torch.Tensor) -> torch.Tensor:
        return nn.functional.one_hot(index.squeeze(-1).long(), self.vocabulary_size).float()


def resolve_demos_path(path: str | Path) -> Path:
    """A path as given, else a file of the bundled ``data/`` folder by name."""
    p = Path(path)
    if p.exists():
        return p
    bundled = DEMOS_DIR / p.name
    if bundled.exists():
        return bundled
    raise DemonstrationsError(
        f"demonstrations file {str(path)!r} not found; bundled sets: {bundled_sets()}"
    )


def bundled_sets() -> str:
    """The bundled demonstration sets, one group per task (``fetch_push_{codes_test,...}.jsonl``),
    short enough for one line."""
    groups: dict[str, list[str]] = {}
    for f in sorted(DEMOS_DIR.glob("*.jsonl")):
        found = re.match(r"(.+?)_((?:places|codes|english).*)", f.stem)
        if found:  # not the language prior's sentences
            groups.setdefault(found[1], []).append(found[2])
    return "; ".join(f"{task}_{{{','.join(kinds)}}}.jsonl" for task, kinds in groups.items())


def read_eval_lines(path: str | Path, goal_dim: int = 3) -> list[tuple[object, list | None]]:
    """An evaluation file: demonstrations whose ``goal`` may be ``null`` (an instruction that
    should not be understood). Returns ``(instruction, goal or None)`` per line."""
    path = resolve_demos_path(path)
    lines = []
    for lineno, line in _read_lines(path, "instructions"):
        if not line.strip():
            continue
        record = _parse_line(line, f"{path}:{lineno}")
        goal = record["goal"]
        instruction = record["instruction"]
        if isinstance(instruction, list):
            instruction = _check_instruction(instruction, f"{path}:{lineno}")
        elif not isinstance(instruction, str):
            raise DemonstrationsError(
                f"{path}:{lineno}: instruction {instruction!r} must be a string or a list of numbers"
            )
        lines.append(
            (
                instruction,
                None if goal is None else _check_goal(goal, goal_dim, f"{path}:{lineno}"),
            )
        )
    if not lines:
        raise DemonstrationsError(f"{path}: no instructions (the file is empty)")
    return lines


def _read_lines(path: Path, what: str) -> list[tuple[int, str]]:
    """``(line number, line)`` of a UTF-8 file of at most :data:`MAX_DEMOS_BYTES`."""
    if not path.is_file():
        raise DemonstrationsError(f"{what} {str(path)!r} is not a file")
    if path.stat().st_size > MAX_DEMOS_BYTES:
        raise DemonstrationsError(
            f"{what} {str(path)!r} is {path.stat().st_size} bytes; at most {MAX_DEMOS_BYTES} are read"
        )
    try:
        with open(path, encoding="utf-8") as f:
            return list(enumerate(f, start=1))
    except UnicodeDecodeError:
        raise DemonstrationsError(f"{what} {str(path)!r} is not UTF-8 text") from None


def _parse_line(line: str, where: str) -> dict:
    try:
        record = json.loads(line)
    except json.JSONDecodeError as err:
        raise DemonstrationsError(f"{where}: not valid JSON ({err.msg})") from None
    except RecursionError:
        raise DemonstrationsError(f"{where}: not valid JSON (nested too deep)") from None
    if not isinstance(record, dict) or not {"instruction", "goal"} <= set(record):
        raise DemonstrationsError(
            f"{where}: each line must be an object with keys 'instruction' and 'goal'"
        )
    return record


def load_demonstrations(
    path: str | Path,
    goal_dim: int = 3,
    encoder: str = "auto",
    familiarity_threshold: float = 0.5,
    prior: str | None = None,
    goal_box: tuple[torch.Tensor, torch.Tensor] | None = None,
    model: str = "",
    same_goal: float = DUPLICATE_TOLERANCE,
    box_margin: float = GOAL_BOX_MARGIN,
) -> InstructionSet:
    """Reads and validates a demonstrations file; every problem names the line and the value.

    With ``goal_box`` (the task's), a goal more than ``box_margin`` outside it is an error: one
    stray line would otherwise inflate the calibrated refusal threshold. The same
    instruction demonstrated with goals more than ``same_goal`` apart is an error too: the set
    contradicts itself. :func:`read_instructions` passes the task's success radius as both: the
    task cannot tell apart two goals within it, and a goal that close to the box is met by one
    the planner finds inside (:data:`DUPLICATE_TOLERANCE` and :data:`GOAL_BOX_MARGIN` where it
    has none).

    ``encoder``: ``auto`` (numbers → numeric, strings → symbolic), or one of ``symbolic``,
    ``numeric``, ``language``. A language set loads the spatial-language prior (``prior``: a
    file; the bundled one by default) and teaches it the demonstrations' sentences; ``model``:
    the sentence model it reads them with (``""``: the bundled MiniLM), the one the prior was
    trained on.
    """
    user_encoder = None
    if callable(encoder) or is_import_path(str(encoder)):
        user_encoder = resolve(encoder, "instructions.encoder")[0]
    elif encoder not in ENCODERS:
        raise DemonstrationsError(
            f"instruction encoder {encoder!r}; valid: {', '.join(ENCODERS)} or 'module:callable'"
        )
    path = resolve_demos_path(path)
    instructions, goals, first_line, linenos = [], [], {}, []
    for lineno, line in _read_lines(path, "demonstrations"):
        if not line.strip():
            continue
        where = f"{path}:{lineno}"
        record = _parse_line(line, where)
        instruction = _check_instruction(record["instruction"], where)
        goal = _check_goal(record["goal"], goal_dim, where)
        if goal_box is not None:
            _check_in_box(goal, goal_box, where, box_margin)
        key = json.dumps(instruction)
        if key in first_line:
            other_line, other = first_line[key]
            gap = float(torch.tensor(goal).sub(torch.tensor(other)).norm())
            if gap > same_goal:
                raise DemonstrationsError(
                    f"{where}: instruction {instruction!r} is demonstrated at line {other_line} "
                    f"with a goal {gap:.3f} away, more than {same_goal:g} (the task's success "
                    f"radius); one instruction, one goal"
                )
        else:
            first_line[key] = (lineno, goal)
        instructions.append(instruction)
        goals.append(goal)
        linenos.append(lineno)
    if not instructions:
        raise DemonstrationsError(f"{path}: no demonstrations (the file is empty)")
    _check_alike(path, instructions, linenos, lengths=user_encoder is None)
    goals_t = torch.tensor(goals, dtype=torch.float32)
    if user_encoder is not None:
        vocabulary = tuple(dict.fromkeys(_hashable(i) for i in instructions))
        codes = torch.tensor([[vocabulary.index(_hashable(i))] for i in instructions])
        custom = InstructionSet(CUSTOM, instructions, codes, goals_t, vocabulary, user_encoder)
        custom.custom_table  # noqa: B018 - a wrong encoder is one line, here, before any training
        return custom
    found = SYMBOLIC if isinstance(instructions[0], str) else NUMERIC
    wanted = {"auto": found, LANGUAGE: SYMBOLIC}.get(encoder, encoder)
    if wanted != found:
        raise DemonstrationsError(
            f"{path}: encoder {encoder!r} needs {'string' if wanted == SYMBOLIC else 'numeric'} "
            f"instructions; this file has {'string' if found == SYMBOLIC else 'numeric'} ones"
        )
    if found == SYMBOLIC:
        vocabulary = tuple(dict.fromkeys(instructions))
        codes = torch.tensor([[vocabulary.index(i)] for i in instructions], dtype=torch.int64)
        if encoder != LANGUAGE:
            return InstructionSet(SYMBOLIC, instructions, codes, goals_t, vocabulary)
        embedder = SentenceEmbedder(name=model)
        if model:
            embedder.model  # noqa: B018 - a model that cannot load is its own line, first
        try:
            net, known, meta = load_prior(prior)
        except CheckpointError as err:
            raise ConfigError(f"recipe key 'instructions.prior': {err}") from None
        if meta["model"] != model:
            read_by = repr(meta["model"]) if meta["model"] else "the bundled all-MiniLM-L6-v2"
            fix = (
                f"train one for this model (goalmap train-language-prior --model {model} --out "
                "FILE) and set instructions.prior to it"
                if model
                else f"set instructions.model={meta['model']}"
            )
            raise ConfigError(
                f"recipe key 'instructions.model': {model!r}"
                f"{'' if model else ' (the bundled all-MiniLM-L6-v2)'}, but the language prior "
                f"{str(prior or 'bundled')!r} reads sentences embedded by {read_by}; {fix}"
            )
        features = LanguageFeatures(net, known, familiarity_threshold, embedder)
        features.teach(vocabulary)
        return InstructionSet(LANGUAGE, instructions, codes, goals_t, vocabulary, features)
    return InstructionSet(NUMERIC, instructions, torch.tensor(instructions), goals_t)


def _check_alike(path, instructions: list, linenos: list[int], lengths: bool) -> None:
    """Every instruction of one kind (strings or lists of numbers) and, with ``lengths``, every
    list of one length: else one line naming the first line unlike the first instruction's."""
    first = instructions[0]
    for n, i in zip(linenos, instructions, strict=True):
        if isinstance(i, str) != isinstance(first, str):
            raise DemonstrationsError(
                f"{path}:{n}: mixes string and numeric instructions (line {linenos[0]} is of the "
                f"other kind); use one kind"
            )
        if lengths and not isinstance(i, str) and len(i) != len(first):
            raise DemonstrationsError(
                f"{path}:{n}: a numeric instruction of {len(i)} numbers where line {linenos[0]}'s "
                f"has {len(first)}; every instruction of a set has one length"
            )


def demonstrations_file(name: str, task: str) -> str:
    """``instructions.demonstrations``, or where it is empty the task's bundled places; a task
    with none is one line naming the key."""
    if name:
        return name
    if task in BUNDLED_DEMONSTRATIONS:
        return BUNDLED_DEMONSTRATIONS[task]
    raise ConfigError(
        f"recipe key 'instructions.demonstrations': {task!r} has no bundled demonstrations; "
        f'set it to a JSON-lines file of {{"instruction": ..., "goal": [...]}} lines '
        f"(docs/own_task.md). Policy training alone needs none."
    )


def read_instructions(cfg, env, path: str | Path | None = None) -> InstructionSet:
    """The demonstrations of an ``instructions`` section (or ``path``) with its encoder
    settings, their goals checked against the goal dimension and box of ``env`` (an ``env``
    section, an id or a :class:`~torchrl_goalmap.envs.GoalTask`; the box where it has one)."""
    task = describe_task(env)
    return load_demonstrations(
        path if path is not None else demonstrations_file(cfg.demonstrations, task.id),
        goal_dim=task.goal_dim,
        encoder=cfg.encoder,
        familiarity_threshold=cfg.familiarity_threshold,
        prior=cfg.prior or None,
        goal_box=task.box if task.goal_low is not None else None,
        model=cfg.model,
        same_goal=task.success_radius or DUPLICATE_TOLERANCE,
        box_margin=task.success_radius or GOAL_BOX_MARGIN,
    )


def _check_in_box(goal: list[float], box, where: str, margin: float) -> None:
    low, high = (b.tolist() for b in box)
    for axis, (v, lo, hi) in enumerate(zip(goal, low, high, strict=True)):
        if not lo - margin <= v <= hi + margin:
            raise DemonstrationsError(
                f"{where}: goal {goal} lies outside the task's goal box on axis {axis} "
                f"({v:.3f} not in [{lo:.3f}, {hi:.3f}] +- {margin:g})"
            )


def _check_instruction(value, where: str):
    if isinstance(value, str):
        if not value.strip():
            raise DemonstrationsError(f"{where}: empty instruction string")
        return value
    if isinstance(value, list) and value and all(_is_number(v) for v in value):
        return [float(v) for v in value]
    raise DemonstrationsError(
        f"{where}: instruction {value!r} must be a string or a non-empty list of numbers"
    )


def _check_goal(value, goal_dim: int, where: str) -> list[float]:
    if not isinstance(value, list) or not all(_is_number(v) for v in value):
        raise DemonstrationsError(f"{where}: goal {value!r} must be a list of {goal_dim} numbers")
    if len(value) != goal_dim:
        raise DemonstrationsError(
            f"{where}: goal {value!r} has length {len(value)}; expected {goal_dim}, the task's goal dimension"
        )
    return [float(v) for v in value]


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
