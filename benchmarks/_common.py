"""What every benchmark result carries: the commit and the machine it was measured on
(``torchrl_goalmap.record.write_result``, the one writer of result files)."""

from __future__ import annotations

from pathlib import Path

from torchrl_goalmap.record import commit, machine, write_result

RESULTS = Path(__file__).parent / "results"

__all__ = ["RESULTS", "commit", "machine", "write_json", "write_result"]


def write_json(name: str, payload: dict) -> Path:
    return write_result(RESULTS / name, payload)
