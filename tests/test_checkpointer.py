"""The run checkpoint on its own: parts saved and restored together, one kept, the generators
restored last, and every bad checkpoint one line that names it."""

import json
import shutil

import pytest
import torch
from torchrl.checkpoint import Checkpoint

from torchrl_goalmap.errors import CheckpointError
from torchrl_goalmap.run_files import TRAIN_STATE_FILE
from torchrl_goalmap.training.checkpointer import RNG, RunCheckpoint, StatePart, rng_part


def _parts(seed: int):
    torch.manual_seed(seed)
    net = torch.nn.Linear(3, 2)
    optim = torch.optim.Adam(net.parameters())
    net(torch.ones(1, 3)).sum().backward()
    optim.step()
    return {"net": net, "optim": optim}


def test_parts_and_progress_come_back_as_saved_and_one_checkpoint_is_kept(tmp_path):
    checkpoints = RunCheckpoint(tmp_path, "train")
    assert checkpoints.latest() is None and checkpoints.progress() is None
    saved = _parts(0)
    checkpoints.save(100, saved, {"env_steps": 100, "evals": [{"success_rate": 0.1 + 0.2}]})
    checkpoints.save(200, saved, {"env_steps": 200, "evals": [{"success_rate": 0.1 + 0.2}]})
    assert [p.name for p in checkpoints.directory.iterdir()] == ["train-000000000200"]
    progress = checkpoints.progress()
    assert progress["env_steps"] == 200 and progress["evals"][0]["success_rate"] == 0.1 + 0.2
    fresh = _parts(1)
    checkpoints.restore(fresh)
    for k, v in saved["net"].state_dict().items():
        assert torch.equal(v, fresh["net"].state_dict()[k])
    assert fresh["optim"].state_dict()["state"][0]["step"] == 1
    assert RunCheckpoint(tmp_path, "bc").latest() is None  # kinds apart


def test_the_generators_are_restored_after_every_other_part(tmp_path):
    checkpoints = RunCheckpoint(tmp_path, "train")
    torch.manual_seed(3)
    checkpoints.save(1, {"draws": StatePart(dict, None), RNG: rng_part()}, {"env_steps": 1})
    expected = torch.rand(4)
    # a part whose restore draws: the generators it leaves are overwritten by the saved ones
    checkpoints.restore({"draws": StatePart(dict, lambda s: torch.rand(100)), RNG: rng_part()})
    assert torch.equal(torch.rand(4), expected)


def test_a_newer_checkpoint_that_does_not_read_is_one_line_and_kept(tmp_path):
    checkpoints = RunCheckpoint(tmp_path, "train")
    checkpoints.save(100, _parts(0), {"env_steps": 100})
    newer = checkpoints.directory / "train-000000000300"
    shutil.copytree(checkpoints.latest(), newer)
    (newer / "manifest.json").write_text("{")
    with pytest.raises(CheckpointError, match="train-000000000300.*unreadable") as err:
        checkpoints.progress()
    assert "\n" not in str(err.value) and newer.exists()


def test_another_format_an_earlier_one_and_a_part_that_does_not_fit_are_one_line(tmp_path):
    checkpoints = RunCheckpoint(tmp_path / "a", "train")
    found = checkpoints.save(100, _parts(0), {"env_steps": 100})
    with pytest.raises(CheckpointError, match="does not fit this run") as err:
        checkpoints.restore({"net": torch.nn.Linear(5, 2)})
    assert "\n" not in str(err.value)
    manifest = json.loads((found / "manifest.json").read_text())
    manifest["metadata"]["goalmap_format"] = "someone.else/1"
    (found / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="has format 'someone.else/1'"):
        checkpoints.progress()

    earlier = RunCheckpoint(tmp_path / "b", "train")
    earlier.directory.mkdir(parents=True)
    torch.save({"format": "torchrl_goalmap.train_state/3"}, earlier.directory / TRAIN_STATE_FILE)
    with pytest.raises(CheckpointError, match="earlier goalmap format"):
        earlier.progress()


def test_a_checkpoint_is_torchrls_own(tmp_path):
    """Any TorchRL tool reads it: a manifest of named parts, each with its payload."""
    checkpoints = RunCheckpoint(tmp_path, "train")
    found = checkpoints.save(100, _parts(0), {"env_steps": 100})
    assert Checkpoint.is_checkpoint(found)
    assert set(Checkpoint.manifest(found)["components"]) == {"net", "optim", "progress"}
    net = torch.nn.Linear(3, 2)
    assert Checkpoint(net=net).load(found, components=["net"]).loaded == {"net"}


def test_a_truncated_part_is_corrupt_not_a_misfit(tmp_path):
    checkpoints = RunCheckpoint(tmp_path, "train")
    found = checkpoints.save(100, _parts(0), {"env_steps": 100})
    part = found / Checkpoint.manifest(found)["components"]["net"]["path"] / "state.pt"
    part.write_bytes(part.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="'net' is corrupt or not a torch file"):
        checkpoints.restore(_parts(1))
