"""Use cases, side by side: the run stages (train, evaluate), adapt, follow and the zoo.

Import the one you use (``from torchrl_goalmap.workflows.adapt import adapt``); a helper two of
them share lives in :mod:`torchrl_goalmap.workflows.common`.
"""
