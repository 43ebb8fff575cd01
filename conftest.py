import os

import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering for `follow --video`
# One torch thread in every test process and in the commands the tests start: the thread
# count changes float sums, and the bit-identity tests compare runs made apart.
os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def reach_env():
    from torchrl_goalmap.envs import make_env

    env = make_env("FetchReach-v4", seed=0)
    yield env
    env.close()


# The fast tier (`make test-fast`): no training beyond a few updates, no worker processes, no
# subprocess CLI runs. These files hold the rest and run in `make test`.
SLOW_FILES = {
    "test_learning.py",
    "test_collection.py",
    "test_smoke.py",
    "test_resume.py",
    "test_harness.py",
    "test_zoo.py",
    "test_experiments.py",
    "test_stops.py",
}


# The longest files first: pytest-xdist (make test) hands out whole files in collection order,
# and a long file picked up last keeps one worker busy while the other idles.
LONGEST_FIRST = [
    "test_smoke.py",
    "test_ray.py",
    "test_learning.py",
    "test_stops.py",
    "test_baselines.py",
    "test_adapt.py",
    "test_reproducible.py",
    "test_experiments.py",
    "test_collection.py",
    "test_language.py",
]


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in SLOW_FILES:
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
