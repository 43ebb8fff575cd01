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


def test_reduced_action_spaces_give_the_actor_another_output_size():
    import torch

    from torchrl_goalmap.envs import make_env
    from torchrl_goalmap.modules.agent import make_agent

    env = make_env("FetchReach-v4", seed=0, action_frame="xyz_only")
    agent = make_agent(env, (8,))
    assert env.action_spec.shape[-1] == 3 and agent.actor.module.mlp[-1].out_features == 3
    td = env.reset()
    td["action"] = torch.tensor([0.0, 0.0, 1.0])
    z0 = td["achieved_goal"][2].item()
    td = env.step(td)
    assert td["next", "achieved_goal"][2] > z0 + 0.005  # dz reaches the env as dz
    env.close()
    env = make_env("FetchPush-v4", seed=0, action_frame="planar")
    frame = env.transform[-1]
    full = frame._inv_apply_transform(torch.tensor([[0.3, -0.2]]))
    assert torch.equal(full, torch.tensor([[0.3, -0.2, 0.0, 0.0]]))  # no dz, no gripper command
    env.close()


def test_a_policy_loaded_into_an_env_of_another_action_size_names_the_mismatch():
    from torchrl_goalmap.assets import zoo_path
    from torchrl_goalmap.errors import CheckpointError
    from torchrl_goalmap.modules.agent import load_policy

    env = make_env("FetchReach-v4", action_frame="xyz_only")
    with pytest.raises(CheckpointError, match=r"env.action_frame.*size mismatch"):
        load_policy(zoo_path("FetchReach-v4"), env, "FetchReach-v4")
    env.close()
