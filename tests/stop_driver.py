"""Runs the goalmap CLI and SIGKILLs its whole process group (collector workers included, as a
preempted job dies) at a chosen moment, given as ``GOALMAP_TEST_KILL``:

- ``update:N``: at the N-th gradient update of this process (in the middle of an update cycle);
- ``checkpoint:N``: halfway through writing the N-th checkpoint of this process (its buffer
  file written, its state file not).

Without the variable it is the plain CLI.
"""

import os
import signal
import sys


def _die():
    os.killpg(os.getpgid(0), signal.SIGKILL)


def _arm(where: str, n: int) -> None:
    from torchrl_goalmap.training import policy

    count = 0
    if where == "update":
        update = policy.DDPGUpdater.update

        def counted_update(self, batch):
            nonlocal count
            count += 1
            if count == n:
                _die()
            return update(self, batch)

        policy.DDPGUpdater.update = counted_update
    elif where == "checkpoint":
        save_buffer = policy.save_buffer

        def dies_midway(buffer, path):
            nonlocal count
            save_buffer(buffer, path)
            count += 1
            if count == n:
                _die()

        policy.save_buffer = dies_midway
    else:
        raise SystemExit(f"GOALMAP_TEST_KILL={where}:{n}; valid: update:N, checkpoint:N")


if __name__ == "__main__":
    if "GOALMAP_TEST_KILL" in os.environ:
        where, n = os.environ["GOALMAP_TEST_KILL"].split(":")
        _arm(where, int(n))
    from torchrl_goalmap.cli import main

    sys.exit(main(sys.argv[1:]))
