import os

import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering for `follow --video`
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def reach_env():
    from torchrl_goalmap.envs import make_env

    env = make_env("FetchReach-v4", seed=0)
    yield env
    env.close()
