"""Runs the goalmap CLI and SIGKILLs its whole process group (collector workers included, as a
preempted job dies) at a chosen moment, given as ``GOALMAP_TEST_KILL``:

- ``update:N``: at the N-th optimiser step of this process (DDPG: in the middle of an update
  cycle; behaviour cloning: between two steps);
- ``checkpoint:N``: halfway through writing the N-th checkpoint of this process (policy
  training: its buffer file written, its state file not; behaviour cloning: its state written
  to the temporary file, not yet switched in).

Without the variable it is the plain CLI.
"""

import os
import signal
import sys
from pathlib import Path


def _die():
    os.killpg(os.getpgid(0), signal.SIGKILL)


def _arm(where: str, n: int) -> None:
    import torch

    from torchrl_goalmap import checkpoint
    from torchrl_goalmap.run_files import BC_STATE_FILE
    from torchrl_goalmap.training import policy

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
        save_buffer, save = policy.save_buffer, checkpoint.save

        def dies_midway(buffer, path):
            nonlocal count
            save_buffer(buffer, path)
            count += 1
            if count == n:
                _die()

        def bc_dies_midway(obj, path):
            nonlocal count
            if Path(path).name != BC_STATE_FILE:
                return save(obj, path)
            count += 1
            if count == n:
                torch.save(obj, Path(path).with_suffix(".pt.tmp"))
                _die()
            return save(obj, path)

        policy.save_buffer, checkpoint.save = dies_midway, bc_dies_midway
    else:
        raise SystemExit(f"GOALMAP_TEST_KILL={where}:{n}; valid: update:N, checkpoint:N")


if __name__ == "__main__":
    if "GOALMAP_TEST_KILL" in os.environ:
        where, n = os.environ["GOALMAP_TEST_KILL"].split(":")
        _arm(where, int(n))
    from torchrl_goalmap.cli import main

    sys.exit(main(sys.argv[1:]))
