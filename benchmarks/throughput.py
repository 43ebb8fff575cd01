"""Collection steps/s of the training path next to a raw gymnasium loop, and the time of one
DDPG update next to the same update written in plain PyTorch — in one run, on one machine.

    python benchmarks/throughput.py [--task FetchPush-v4] [--steps 5000] [--workers 2]

Also the whole training loop's env steps/s with the sync and the async collector.

Writes benchmarks/results/throughput.json and throughput.png.
"""
from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from _common import RESULTS, write_json
from tensordict.nn import TensorDictSequential
from torch import nn

from torchrl_goalmap import keys
from torchrl_goalmap.agent import make_agent
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import _make_gym, make_env
from torchrl_goalmap.exploration import GaussianEpsilonNoise
from torchrl_goalmap.her import make_her_buffer
from torchrl_goalmap.losses import GoalDDPGLoss
from torchrl_goalmap.normalizer import NormalizerSnapshot
from torchrl_goalmap.train_policy import DDPGUpdater, make_collector, shutdown_collector


def raw_gymnasium(task: str, steps: int) -> float:
    env: gym.Env = _make_gym(task)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def training_path(task: str, steps: int, workers: int) -> float:
    recipe = load_recipe(None, [f"env.task={task}", f"policy.workers={workers}",
                                f"policy.frames_per_batch={100 * workers}"])
    env = make_env(task, seed=0)
    agent = make_agent(env)
    policy = TensorDictSequential(agent.actor.collection_copy(NormalizerSnapshot(agent.normalizer)),
                                  GaussianEpsilonNoise(env.action_spec))
    collector = make_collector(env, task, 0, policy, recipe.policy, steps + 2 * 100 * workers)
    it = iter(collector)
    next(it)  # start-up (process spawn, first reset) is not throughput
    n, t0 = 0, time.perf_counter()
    for batch in it:
        n += batch.numel()
        if n >= steps:
            break
    rate = n / (time.perf_counter() - t0)
    shutdown_collector(collector)
    return rate


class PlainDDPG:
    """The same update in plain PyTorch: normalise, clipped TD(0) target, action L2, Polyak."""

    def __init__(self, obs_dim, goal_dim, act_dim, gamma=0.98, cells=256):
        def mlp(i, o):
            return nn.Sequential(nn.Linear(i, cells), nn.ReLU(), nn.Linear(cells, cells), nn.ReLU(),
                                 nn.Linear(cells, cells), nn.ReLU(), nn.Linear(cells, o))
        self.actor, self.critic = mlp(obs_dim + goal_dim, act_dim), mlp(obs_dim + goal_dim + act_dim, 1)
        self.actor_t, self.critic_t = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        self.oa = torch.optim.Adam(self.actor.parameters(), 1e-3)
        self.oc = torch.optim.Adam(self.critic.parameters(), 1e-3)
        self.gamma = gamma
        self.obs_mean, self.obs_std = torch.zeros(obs_dim), torch.ones(obs_dim)
        self.goal_mean, self.goal_std = torch.zeros(goal_dim), torch.ones(goal_dim)

    def _x(self, o, g):
        o = ((o.clamp(-200, 200) - self.obs_mean) / self.obs_std).clamp(-5, 5)
        g = ((g.clamp(-200, 200) - self.goal_mean) / self.goal_std).clamp(-5, 5)
        return torch.cat([o, g], -1)

    def update(self, o, g, a, r, o2, g2):
        x, x2 = self._x(o, g), self._x(o2, g2)
        with torch.no_grad():
            a2 = torch.tanh(self.actor_t(x2))
            target = (r + self.gamma * self.critic_t(torch.cat([x2, a2], -1))).clamp(-1 / (1 - self.gamma), 0)
        loss_c = (self.critic(torch.cat([x, a], -1)) - target).pow(2).mean()
        pi = torch.tanh(self.actor(x))
        q = self.critic(torch.cat([x, pi], -1))
        loss_a = -q.mean() + pi.pow(2).mean()
        self.oc.zero_grad()
        self.oa.zero_grad()
        loss_c.backward(inputs=list(self.critic.parameters()))
        loss_a.backward(inputs=list(self.actor.parameters()))
        self.oc.step()
        self.oa.step()

    @torch.no_grad()
    def polyak(self, tau=0.05):
        for net, tgt in ((self.actor, self.actor_t), (self.critic, self.critic_t)):
            for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                pt.lerp_(p, tau)


def time_ms(fn, repeats: int) -> float:
    for _ in range(10):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def update_times(task: str, repeats: int) -> dict:
    env = make_env(task, seed=0)
    batch = env.rollout(256, break_when_any_done=False)
    batch["next", keys.REWARD] = -torch.ones(256, 1)
    recipe = load_recipe(None, [f"env.task={task}"])
    agent = make_agent(env)
    updater = DDPGUpdater(GoalDDPGLoss(agent.actor, agent.critic), recipe.policy)
    obs_dim, goal_dim = batch[keys.OBSERVATION].shape[-1], batch[keys.GOAL].shape[-1]
    plain = PlainDDPG(obs_dim, goal_dim, batch[keys.ACTION].shape[-1])
    t = (batch[keys.OBSERVATION], batch[keys.GOAL], batch[keys.ACTION], batch["next", keys.REWARD],
         batch["next", keys.OBSERVATION], batch["next", keys.GOAL])

    def goalmap_update():
        updater.update(batch)
        updater.update_targets()

    def plain_update():
        plain.update(*t)
        plain.polyak()

    # interleave the two so that machine noise hits both alike
    out = {"goalmap": [], "plain_torch": []}
    for _ in range(5):
        out["goalmap"].append(time_ms(goalmap_update, repeats // 5))
        out["plain_torch"].append(time_ms(plain_update, repeats // 5))
    rb = make_her_buffer(100_000, 256)
    rb.extend(env.rollout(5000, break_when_any_done=False).reshape(-1))
    rb.sample()
    return {k: statistics.median(v) for k, v in out.items()} | {
        "her_sample_256": time_ms(rb.sample, repeats)}


def training_loop(task: str, steps: int, workers: int) -> dict:
    """Env steps per second of the whole training loop (collection + 40 updates per 200 steps,
    the Push recipe's cycle), sync and async collectors, evaluation off."""
    from torchrl_goalmap.train_policy import train_policy

    out = {}
    for mode, threads in (("sync", 2), ("async", 1)):  # async: one core for the learner
        torch.set_num_threads(threads)
        recipe = load_recipe(None, [f"env.task={task}", f"policy.workers={workers}",
                                    "policy.frames_per_batch=200", "policy.updates_per_batch=40",
                                    f"policy.total_frames={steps}", "policy.eval_every_frames=0",
                                    "policy.eval_episodes=1", "policy.goal_pairs_episodes=0",
                                    "policy.buffer_size=100000", f"policy.collector={mode}"])
        result = train_policy(recipe, progress=False)
        out[mode] = result.env_steps / result.wall_time_s
        out[f"{mode}_torch_threads"] = threads
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="FetchPush-v4")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    np.random.seed(0)

    raw = raw_gymnasium(args.task, args.steps)
    single = training_path(args.task, args.steps, 1)
    multi = training_path(args.task, args.steps, args.workers) if args.workers > 1 else None
    loop = training_loop(args.task, args.steps, args.workers) if args.workers > 1 else None
    torch.set_num_threads(1)
    updates = update_times(args.task, args.repeats)
    collect = {"raw_gymnasium": raw, "training_path": multi or single, "workers": args.workers,
               "training_path_per_worker": (multi or single) / args.workers,
               "training_path_1_worker": single,
               "ratio_per_core_to_raw": (multi or single) / args.workers / raw}
    path = write_json("throughput.json", {
        "command": "python benchmarks/throughput.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "task": args.task, "steps": args.steps,
        "collect_steps_per_s": collect,
        "update_ms": {"plain_torch": updates["plain_torch"], "goalmap": updates["goalmap"],
                      "her_sample_256": updates["her_sample_256"], "torch_threads": 1},
        "training_loop_steps_per_s": loop,
    })
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    names = ["raw gymnasium", "training path\n1 worker", f"training path\n{args.workers} workers"]
    axes[0].bar(names, [raw, single, multi or 0])
    axes[0].set_ylabel(f"{args.task} steps/s")
    axes[1].bar(["plain PyTorch", "torchrl_goalmap"], [updates["plain_torch"], updates["goalmap"]])
    axes[1].set_ylabel("one DDPG update incl. target update (ms)")
    fig.tight_layout()
    fig.savefig(RESULTS / "throughput.png", dpi=120)
    print(f"wrote {path}")
    print(collect, updates, loop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
