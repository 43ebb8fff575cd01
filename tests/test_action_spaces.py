"""New action spaces: the env sees the policy's displacement in another frame."""

import pytest
import torch

from torchrl_goalmap import keys
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.envs.action_spaces import FRAMES
from torchrl_goalmap.errors import ConfigError


def _displacement(frame, action):
    env = make_env("FetchReach-v4", seed=0, action_frame=frame)
    td = env.reset()
    start = td[keys.ACHIEVED_GOAL].clone()
    for _ in range(3):
        td["action"] = action.clone()
        td = env.step(td)["next"]
    env.close()
    return td[keys.ACHIEVED_GOAL] - start


def test_mirrored_frame_mirrors_the_motion():
    push_left = torch.tensor([0.0, 1.0, 0.0, 0.0])
    plain, mirrored = _displacement("identity", push_left), _displacement("mirror_y", push_left)
    assert plain[1] > 0.01 and mirrored[1] < -0.01
    torch.testing.assert_close(mirrored[1], -plain[1], atol=3e-3, rtol=0)


def test_permuted_axes_move_another_axis():
    push_x = torch.tensor([1.0, 0.0, 0.0, 0.0])
    moved = _displacement("permute_xyz", push_x)  # policy x drives the env's z
    assert moved[2].abs() > 0.01 and moved[0].abs() < moved[2].abs() / 3


def test_unknown_frame_lists_the_valid_ones():
    with pytest.raises(ConfigError, match="unknown env.action_frame 'spin'; valid: identity"):
        make_env("FetchReach-v4", action_frame="spin")
    assert "rotate_z_90" in FRAMES
