"""Runs the goalmap CLI and SIGKILLs its whole process group (collector workers included, as a
preempted job dies) at a chosen moment, given as ``GOALMAP_TEST_KILL``:

- ``update:N``: at the N-th optimiser step of this process (DDPG: in the middle of an update
  cycle; behaviour cloning: between two steps);
- ``checkpoint:N``: halfway through writing the N-th checkpoint of this process (some of its
  parts written to the staging directory, the rest not, nothing switched in).

Without the variable it is the plain CLI.
"""

import os
import signal
import sys


def _die():
    os.killpg(os.getpgid(0), signal.SIGKILL)


def _arm(where: str, n: int) -> None:
    import torch
    from torchrl.checkpoint import StateDictCheckpointAdapter

    count = 0
    if where == "update":
        step = torch.optim.Adam.step

        def counted_step(self, *args, **kwargs):
            nonlocal count
            count += 1
            if count == n:
                _die()
            return step(self, *args, **kwargs)

        torch.optim.Adam.step = counted_step
    elif where == "checkpoint":
        from torchrl_goalmap.training.checkpointer import RunCheckpoint

        save, save_part = RunCheckpoint.save, StateDictCheckpointAdapter.save
        written = -1  # parts of the checkpoint being written (-1: none is)

        def counted_save(self, *args, **kwargs):
            nonlocal count, written
            count += 1
            written = 0 if count == n else -1
            return save(self, *args, **kwargs)

        def dies_midway(self, *args, **kwargs):
            nonlocal written
            out = save_part(self, *args, **kwargs)
            if written >= 0:
                written += 1
                if written == 2:
                    _die()
            return out

        RunCheckpoint.save, StateDictCheckpointAdapter.save = counted_save, dies_midway
    else:
        raise SystemExit(f"GOALMAP_TEST_KILL={where}:{n}; valid: update:N, checkpoint:N")


if __name__ == "__main__":
    if "GOALMAP_TEST_KILL" in os.environ:
        where, n = os.environ["GOALMAP_TEST_KILL"].split(":")
        _arm(where, int(n))
    from torchrl_goalmap.cli import main

    sys.exit(main(sys.argv[1:]))
