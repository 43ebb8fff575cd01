"""Data: demonstration files and instruction sets, the HER replay buffer, goal-reaching pairs."""

from torchrl_goalmap.data.goal_pairs import goal_pairs, load_goal_pairs, save_goal_pairs
from torchrl_goalmap.data.her import make_her_buffer
from torchrl_goalmap.data.instructions import (
    InstructionSet,
    load_demonstrations,
    read_eval_lines,
    read_instructions,
)

__all__ = [
    "InstructionSet",
    "goal_pairs",
    "load_demonstrations",
    "load_goal_pairs",
    "read_instructions",
    "make_her_buffer",
    "read_eval_lines",
    "save_goal_pairs",
]
