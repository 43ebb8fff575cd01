"""Env factory: float32 goal-based envs; instruction mode hides g* from the policy."""

import numpy as np
import pytest
import torch

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.data.instructions import load_demonstrations
from torchrl_goalmap.envs import TASKS, describe_task, env_goal_box, goal_box, make_env
from torchrl_goalmap.envs.fetch import JointReadout, _register_fetch, share_mujoco_model
from torchrl_goalmap.envs.goal_env import _make_gym
from torchrl_goalmap.errors import ConfigError, UnknownTaskError
from torchrl_goalmap.workflows.train import train_policy


def test_training_env_exposes_goal(reach_env):
    td = reach_env.rollout(3)
    for key in (keys.OBSERVATION, keys.GOAL, keys.ACHIEVED_GOAL):
        assert td[key].dtype == torch.float32
    assert keys.SUCCESS in td[keys.NEXT].keys()


def test_instruction_mode_uses_gstar_and_hides_it():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    env = make_env("FetchReach-v4", seed=0, instructions=iset)
    td = env.rollout(5)
    assert keys.GOAL not in td.keys() and keys.GOAL not in td[keys.NEXT].keys()
    assert keys.INSTRUCTION in td.keys()
    # the env's own goal is g* of the instruction it exposes
    index = td[keys.INSTRUCTION][0].item()
    torch.testing.assert_close(td[keys.TARGET_GOAL][0], iset.goals[index])
    torch.testing.assert_close(
        env.base_env._env.unwrapped.goal, iset.goals[index].double().numpy(), check_dtype=False
    )
    d = (td[keys.NEXT, keys.ACHIEVED_GOAL] - td[keys.TARGET_GOAL]).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(td[keys.NEXT, keys.REWARD], -(d > 0.05).float())
    env.close()


def test_cycle_order_visits_every_instruction():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    env = make_env("FetchReach-v4", seed=0, instructions=iset, instruction_order="cycle")
    seen = {env.reset()[keys.INSTRUCTION].item() for _ in range(len(iset))}
    assert seen == set(range(len(iset)))
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_goal_box_contains_sampled_goals(task):
    low, high = goal_box(task)
    env = make_env(task, seed=1)
    for _ in range(5):
        g = env.reset()[keys.GOAL]
        assert torch.all(g >= low - 1e-5) and torch.all(g <= high + 1e-5)
    env.close()


def test_unknown_task_suggests():
    with pytest.raises(UnknownTaskError, match="did you mean 'FetchReach-v4'"):
        make_env("FetchReach-v3")


# Observation slice of the object's position relative to the gripper (FetchEnv._get_obs).
_OBJECT_REL = slice(6, 9)


@pytest.mark.parametrize("num_envs", [1, 2])
def test_grasped_start_holds_the_object_as_the_gripper_lifts(num_envs):
    env = make_env("FetchPickAndPlace-v4", seed=0, num_envs=num_envs, grasped_start=1.0)
    td = env.reset()
    table = env_goal_box(env)[0][2] if num_envs == 1 else None
    start_z = td[keys.ACHIEVED_GOAL][..., 2].clone()
    assert torch.all(td[keys.OBSERVATION][..., _OBJECT_REL].norm(dim=-1) < 0.04)
    for _ in range(8):  # straight up, fingers closed
        td["action"] = torch.tensor([0.0, 0.0, 1.0, -1.0]).expand(*td.batch_size, 4).clone()
        td = env.step(td)[keys.NEXT]
    assert torch.all(td[keys.ACHIEVED_GOAL][..., 2] > start_z + 0.2)  # it came along
    assert torch.all(td[keys.OBSERVATION][..., _OBJECT_REL].norm(dim=-1) < 0.04)
    if table is not None:
        assert start_z.item() > table + 0.05  # the task itself starts the object on the table
    env.close()


def test_grasped_start_draws_its_fraction_and_leaves_the_rest_as_the_task_starts():
    env = make_env("FetchPickAndPlace-v4", seed=0, grasped_start=0.5)
    table = env_goal_box(env)[0][2]
    held = []
    for _ in range(200):
        td = env.reset()
        grasped = td[keys.OBSERVATION][_OBJECT_REL].norm().item() < 0.04
        if not grasped:  # the task's own start: on the table
            assert abs(td[keys.ACHIEVED_GOAL][2].item() - table.item()) < 0.01
        held.append(grasped)
    assert 0.4 < sum(held) / len(held) < 0.6
    env.close()


@pytest.mark.parametrize("task", ["FetchPush-v4", "FetchReach-v4"])
def test_grasped_start_refuses_tasks_that_cannot_grasp(task, tmp_path):
    with pytest.raises(
        ValueError,
        match=f"grasped_start=0.5: {task} has no object to grasp or a "
        "blocked gripper; only FetchPickAndPlace-v4",
    ):
        make_env(task, grasped_start=0.5)
    with pytest.raises(ValueError, match=r"grasped_start=-0.5: a probability in \(0, 1\]"):
        make_env("FetchPickAndPlace-v4", grasped_start=-0.5)
    with pytest.raises(ConfigError, match=f"'policy.grasped_start': 0.5 with env.task='{task}'"):
        load_recipe(None, [f"env.task={task}", "policy.grasped_start=0.5"])
    with pytest.raises(ConfigError, match=r"'policy.grasped_start': 1.5 must be <= 1.0"):
        load_recipe(None, ["env.task=FetchPickAndPlace-v4", "policy.grasped_start=1.5"])
    # a recipe changed in Python is checked by the training loop before any work
    recipe = load_recipe(None, [f"env.task={task}"])
    recipe.policy.grasped_start = 0.5
    with pytest.raises(ConfigError, match="'policy.grasped_start'"):
        train_policy(recipe, tmp_path, progress=False)
    assert not any(tmp_path.iterdir())


def _trajectories(envs, actions, interleaved):
    """Observations of each env over ``actions`` (one row per step; reset at the time limit),
    the envs stepped in turn (``interleaved``) or each to its end before the next."""
    out = [[env.reset(seed=i)[0]["observation"]] for i, env in enumerate(envs)]

    def step(i, t):
        obs, _, terminated, truncated, _ = envs[i].step(actions[i, t])
        if terminated or truncated:
            obs = envs[i].reset()[0]
        out[i].append(obs["observation"])

    order = (
        [(i, t) for t in range(actions.shape[1]) for i in range(len(envs))]
        if interleaved
        else [(i, t) for i in range(len(envs)) for t in range(actions.shape[1])]
    )
    for i, t in order:
        step(i, t)
    return np.stack([np.stack(o) for o in out])


@pytest.mark.parametrize("task", TASKS)
def test_joint_readout_gives_gymnasiums_own_steps(task):
    import gymnasium as gym

    _register_fetch()
    plain, ours = gym.make(task), _make_gym(task)
    assert isinstance(ours.unwrapped._utils, JointReadout)
    assert not isinstance(plain.unwrapped._utils, JointReadout)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(120, 4))
    for env in (plain, ours):
        env.reset(seed=3)
    for t, action in enumerate(actions):  # 2 resets
        expected, got = plain.step(action), ours.step(action)
        for key, value in expected[0].items():
            assert got[0][key].dtype == value.dtype and got[0][key].shape == value.shape
            np.testing.assert_array_equal(got[0][key], value)
        assert got[1:] == expected[1:]
        if t % 50 == 49:
            expected_obs, got_obs = plain.reset()[0], ours.reset()[0]
            for key, value in expected_obs.items():
                np.testing.assert_array_equal(got_obs[key], value)
    assert ours.unwrapped._utils._index is not None  # the indexed route ran, not the fallback


def test_joint_readout_reindexes_a_new_model_and_defers_what_it_cannot_read():
    from gymnasium_robotics.utils import mujoco_utils

    envs = [_make_gym("FetchPush-v4"), _make_gym("FetchPush-v4")]
    envs[1].reset(seed=1)
    u = envs[0].unwrapped
    u._get_obs()  # indexed against its own model
    share_mujoco_model(envs[::-1])  # env 0 now steps env 1's model
    names = u._model_names.joint_names
    for got, expected in zip(
        u._utils.robot_get_obs(u.model, u.data, names),
        mujoco_utils.robot_get_obs(u.model, u.data, names),
        strict=True,
    ):
        np.testing.assert_array_equal(got, expected)
    assert u._utils._model is u.model
    # no robot joints, or a name the model lacks: gymnasium-robotics' own route and answer
    for names in ((), ("object0:joint",)):
        for got, expected in zip(
            u._utils.robot_get_obs(u.model, u.data, names),
            mujoco_utils.robot_get_obs(u.model, u.data, names),
            strict=True,
        ):
            np.testing.assert_array_equal(got, expected)
    with pytest.raises(AssertionError, match="robot0:no_such_joint"):
        u._utils.robot_get_obs(u.model, u.data, ("robot0:no_such_joint",))
    # an instance made without __init__ (as unpickling does) fails plainly, without recursing
    with pytest.raises(AttributeError, match="_utils"):
        getattr(JointReadout.__new__(JointReadout), "get_site_xpos")  # noqa: B009


def test_shared_model_envs_step_exactly_as_with_their_own_models():
    actions = np.random.default_rng(0).uniform(-1, 1, size=(3, 120, 4))  # 2 resets each
    own = [_make_gym("FetchPush-v4") for _ in range(3)]
    shared = [_make_gym("FetchPush-v4") for _ in range(3)]
    share_mujoco_model(shared)
    assert all(e.unwrapped.model is shared[0].unwrapped.model for e in shared)
    assert len({id(e.unwrapped.data) for e in shared}) == 3
    # One after another with their own models, in turn with one model: a state that leaked
    # through the shared model would change the interleaved run.
    expected = _trajectories(own, actions, interleaved=False)
    got = _trajectories(shared, actions, interleaved=True)
    # Contacts are in it: a gripper pushed its object within the first episode (steps 0-49).
    assert np.abs(expected[:, 49, 3:6] - expected[:, 0, 3:6]).max() > 0.01
    np.testing.assert_array_equal(got, expected)


def test_vector_training_env_shares_one_model_unless_told_not_to():
    env = make_env("FetchPush-v4", seed=0, num_envs=3)
    subs = env.base_env._env.envs
    assert all(e.unwrapped.model is subs[0].unwrapped.model for e in subs)
    assert len({id(e.unwrapped.data) for e in subs}) == 3
    env.rollout(3)
    env.close()
    # collector.share_model=false (a model per env, e.g. for per-env domain randomisation)
    cfg = load_recipe(None, ["collector.share_model=false"]).collector
    assert cfg.share_model is False
    env = make_env("FetchPush-v4", seed=0, num_envs=3, share_model=cfg.share_model)
    assert len({id(e.unwrapped.model) for e in env.base_env._env.envs}) == 3
    env.close()


def test_share_mujoco_model_refuses_different_models():
    envs = [_make_gym("FetchPush-v4"), _make_gym("FetchReach-v4")]
    with pytest.raises(ValueError, match="same MuJoCo model"):
        share_mujoco_model(envs)


def test_the_goal_box_of_a_description_makes_no_env(monkeypatch):
    import gymnasium

    task = describe_task("FetchPush-v4")  # described once, handed down
    first = goal_box(task)[0]
    made = []
    make = gymnasium.make
    monkeypatch.setattr(gymnasium, "make", lambda *a, **k: made.append(a) or make(*a, **k))
    for _ in range(3):
        low, high = goal_box(task)
        low += 1.0  # a copy: the description stays as it was
    assert made == []
    assert torch.equal(goal_box(task)[0], first)
