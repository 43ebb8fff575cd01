"""Collection steps/s of the training path next to a raw gymnasium loop, and the time of one
DDPG update next to the same update written in plain PyTorch — in one run, on one machine.

    python benchmarks/throughput.py [--task FetchPush-v4] [--steps 5000] [--workers 2]

The raw loop is gymnasium's own env (``gym.make``). torchrl_goalmap's env is the same simulator
with its robot joints read by address (``envs.JointReadout``: the same observations, ~20 % less
time per FetchPush step); a raw loop of it runs in each round too, so the ratio against it
(``ratio_per_core_to_raw_goalmap_env``) shows what TorchRL, the vector env and the policy cost
with the readout's gain taken out.

Collection is measured for one worker with one env, and ``--workers`` workers with each number of
envs in ``--envs-per-worker`` (a comma list; gymnasium ``SyncVectorEnv`` inside each worker; the
last is the headline ``training_path``); also the whole training loop's env steps/s with the sync
and the async collector. The headline ratio comes from ``--rounds`` rounds of a raw gymnasium
loop, the headline training path and the raw loop again, each ratio against the mean of its own
round's raw loops (the machine's speed drifts), and is their median. Also ``--workers`` raw loops run
at once, one process each (``raw_gymnasium_concurrent``): what a core gives when every core
steps, the most a ``--workers``-worker collector could reach; its ratio is reported beside the
headline, which stays against the single raw loop. Also ``k`` (the headline's envs per worker)
of torchrl_goalmap's envs, stepping one MuJoCo model, in turn on one core: a worker's
simulators without a vector env or TorchRL.

The update is timed for torchrl_goalmap (``Updater``), TorchRL's own ``DDPGLoss.forward``
route to the same losses, and plain PyTorch with each Adam implementation (default per-tensor
loop, foreach, fused), with in-place ReLUs, with its losses under ``torch.compile``, and with
every choice torchrl_goalmap's update makes (one fused Adam for both networks, one backward).

Writes benchmarks/results/throughput.json and throughput.png.
"""

from __future__ import annotations

import argparse
import copy
import gc
import json
import multiprocessing as mp
import os
import statistics
import sys
import time

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from _common import RESULTS, raw_loop, write_json
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.objectives import DDPGLoss

from torchrl_goalmap import keys
from torchrl_goalmap.collectors.local import make_collector, shutdown_collector
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.data.her import make_her_buffer
from torchrl_goalmap.envs import EnvFactory, make_env
from torchrl_goalmap.envs.fetch import _register_fetch, share_mujoco_model
from torchrl_goalmap.envs.goal_env import _make_gym
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.modules.normalizer import NormalizerSnapshot
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.training.policy import Updater


def _gym(task: str, goalmap_readout: bool) -> gym.Env:
    """gymnasium's own env for ``task`` (``gym.make``), or torchrl_goalmap's (the same env, its
    robot joints read by address: ``envs.JointReadout``, bit-identical observations)."""
    if goalmap_readout:
        return _make_gym(task)
    _register_fetch()
    return gym.make(task)


def raw_gymnasium(
    task: str, steps: int, envs: int = 1, goalmap_readout: bool = False, share_model: bool = False
) -> float:
    """Steps/s of ``envs`` gymnasium envs stepped in turn with random actions, on one core: one
    plain gymnasium env is the headline's baseline; with ``goalmap_readout`` the env as
    torchrl_goalmap makes it; ``envs`` of those with ``share_model`` are a worker's simulators
    with no vector env and no TorchRL."""
    pool = [_gym(task, goalmap_readout) for _ in range(envs)]
    if share_model and envs > 1:
        share_mujoco_model(pool)
    for i, env in enumerate(pool):
        env.reset(seed=i)
    rate = raw_loop(pool, steps)
    for env in pool:
        env.close()
    return rate


def _raw_process(task: str, steps: int, barrier, out) -> None:
    env: gym.Env = _gym(task, goalmap_readout=False)
    env.reset(seed=0)
    barrier.wait()  # every loop starts together, after its process's start-up
    out.put(raw_loop([env], steps))
    env.close()


def raw_gymnasium_concurrent(task: str, steps: int, processes: int) -> list[float]:
    """Steps/s of each of ``processes`` raw loops run at once, one process each: what one core
    gives when every core steps (shared caches, memory, clock), the ceiling of a
    ``processes``-worker collector. Not the headline ratio's baseline (that is one raw loop)."""
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(processes), ctx.Queue()
    procs = [
        ctx.Process(target=_raw_process, args=(task, steps, barrier, out)) for _ in range(processes)
    ]
    for proc in procs:
        proc.start()
    rates = [out.get(timeout=600) for _ in procs]
    for proc in procs:
        proc.join()
    return rates


def training_path(
    task: str, steps: int, workers: int, envs: int = 1, episodes: int = 1, share_model: bool = True
) -> float:
    """Env steps/s of the training path's collector (exploration policy included), ``workers``
    processes of ``envs`` envs each, ``episodes`` episodes per env per batch, at least 4
    batches; ``share_model``: ``collector.share_model`` (False: a MuJoCo model per env)."""
    per_batch = 50 * workers * envs * episodes
    steps = max(steps, 4 * per_batch)
    recipe = load_recipe(
        None,
        [
            f"env.task={task}",
            f"collector.workers={workers}",
            f"collector.envs_per_worker={envs}",
            f"collector.frames_per_batch={per_batch}",
            f"collector.share_model={str(share_model).lower()}",
        ],
    )
    env = make_env(task, seed=0)
    agent = make_agent(env)
    policy = TensorDictSequential(
        agent.actor.collection_copy(NormalizerSnapshot(agent.normalizer)),
        GaussianEpsilonNoise(env.action_spec),
    )
    envs = EnvFactory(task, share_model=recipe.collector.share_model)
    collector = make_collector(envs, 0, policy, recipe.collector, steps + 2 * per_batch, env=env)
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
    """The same update in plain PyTorch: normalise, clipped TD(0) target ``r + γ (1 − terminated)
    Q′(s′, π′(s′))``, action L2, Polyak. Inputs: :func:`plain_inputs` (the terminal mask included, though Fetch never
    terminates, so that the comparison holds for tasks that do).

    ``inplace_arith``: the normaliser and the TD target computed in place on fresh tensors, as
    torchrl_goalmap's; ``foreach_polyak``: the target update as one ``torch._foreach_lerp_``
    (else a ``lerp_`` per tensor, as one writes it).
    """

    def __init__(
        self,
        obs_dim,
        goal_dim,
        act_dim,
        gamma=0.98,
        cells=256,
        foreach=None,
        fused=None,
        compile=False,
        inplace_relu=False,
        one_adam=False,
        inplace_arith=False,
        foreach_polyak=False,
    ):
        def mlp(i, o):
            def relu():
                return nn.ReLU(inplace=inplace_relu)

            return nn.Sequential(
                nn.Linear(i, cells),
                relu(),
                nn.Linear(cells, cells),
                relu(),
                nn.Linear(cells, cells),
                relu(),
                nn.Linear(cells, o),
            )

        self.actor, self.critic = (
            mlp(obs_dim + goal_dim, act_dim),
            mlp(obs_dim + goal_dim + act_dim, 1),
        )
        self.actor_t, self.critic_t = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        adam = {"foreach": foreach, "fused": fused}
        # one_adam: as torchrl_goalmap's updater, one Adam (one parameter group) for both networks
        # and one backward of the sum, the critic's parameters not requiring grad while the
        # actor loss reads them; else an Adam per network and a backward per loss
        self.one_adam = one_adam
        if one_adam:
            self.oa = torch.optim.Adam(
                [*self.actor.parameters(), *self.critic.parameters()], 1e-3, **adam
            )
            self.critic_params = list(self.critic.parameters())
        else:
            self.oa = torch.optim.Adam(self.actor.parameters(), 1e-3, **adam)
            self.oc = torch.optim.Adam(self.critic.parameters(), 1e-3, **adam)
        self.gamma = gamma
        self.obs_mean, self.obs_std = torch.zeros(obs_dim), torch.ones(obs_dim)
        self.goal_mean, self.goal_std = torch.zeros(goal_dim), torch.ones(goal_dim)
        self.inplace_arith, self.foreach_polyak = inplace_arith, foreach_polyak
        # torch.compile (inductor) of the forward and backward of both losses
        self.compiled = compile
        self.losses = torch.compile(self._losses, dynamic=False) if compile else self._losses

    def _x(self, o, g):
        if self.inplace_arith:
            o = o.clamp(-200, 200).sub_(self.obs_mean).div_(self.obs_std).clamp_(-5, 5)
            g = g.clamp(-200, 200).sub_(self.goal_mean).div_(self.goal_std).clamp_(-5, 5)
        else:
            o = ((o.clamp(-200, 200) - self.obs_mean) / self.obs_std).clamp(-5, 5)
            g = ((g.clamp(-200, 200) - self.goal_mean) / self.goal_std).clamp(-5, 5)
        return torch.cat([o, g], -1)

    def _losses(self, o, g, a, r, o2, g2, d):
        x, x2 = self._x(o, g), self._x(o2, g2)
        with torch.no_grad():
            a2 = torch.tanh(self.actor_t(x2))
            q2 = self.critic_t(torch.cat([x2, a2], -1))
            if self.inplace_arith:
                target = (
                    q2.masked_fill_(d, 0.0)
                    .mul_(self.gamma)
                    .add_(r)
                    .clamp_(-1 / (1 - self.gamma), 0)
                )
            else:
                target = (r + self.gamma * q2.masked_fill(d, 0.0)).clamp(-1 / (1 - self.gamma), 0)
        loss_c = (self.critic(torch.cat([x, a], -1)) - target).pow(2).mean()
        pi = torch.tanh(self.actor(x))
        if self.compiled:  # one backward of the sum: the actor loss reads detached critic weights
            frozen = {n: p.detach() for n, p in self.critic.named_parameters()}
            q = torch.func.functional_call(self.critic, frozen, (torch.cat([x, pi], -1),))
        elif self.one_adam:
            for p in self.critic_params:
                p.requires_grad_(False)
            q = self.critic(torch.cat([x, pi], -1))
            for p in self.critic_params:
                p.requires_grad_(True)
        else:
            q = self.critic(torch.cat([x, pi], -1))
        loss_a = -q.mean() + pi.pow(2).mean()
        return loss_c, loss_a

    def update(self, o, g, a, r, o2, g2, d):
        loss_c, loss_a = self.losses(o, g, a, r, o2, g2, d)
        if self.one_adam:
            (loss_c + loss_a).backward()
            self.oa.step()
            self.oa.zero_grad()
            return
        self.oc.zero_grad()
        self.oa.zero_grad()
        if self.compiled:  # a compiled graph is one autograd node for both losses
            (loss_c + loss_a).backward()
        else:
            loss_c.backward(inputs=list(self.critic.parameters()))
            loss_a.backward(inputs=list(self.actor.parameters()))
        self.oc.step()
        self.oa.step()

    @torch.no_grad()
    def polyak(self, tau=0.05):
        if self.foreach_polyak:  # the tensor lists taken once
            if "_lerp_lists" not in self.__dict__:
                self._lerp_lists = (
                    [*self.actor_t.parameters(), *self.critic_t.parameters()],
                    [*self.actor.parameters(), *self.critic.parameters()],
                )
            torch._foreach_lerp_(*self._lerp_lists, tau)
            return
        for net, tgt in ((self.actor, self.actor_t), (self.critic, self.critic_t)):
            for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                pt.lerp_(p, tau)


def copy_weights(src: PlainDDPG, dst: PlainDDPG) -> None:
    """``dst`` takes ``src``'s networks, targets and normaliser statistics."""
    for name in ("actor", "critic", "actor_t", "critic_t"):
        getattr(dst, name).load_state_dict(getattr(src, name).state_dict())
    for name in ("obs_mean", "obs_std", "goal_mean", "goal_std"):
        setattr(dst, name, getattr(src, name).clone())


def plain_inputs(batch) -> tuple[torch.Tensor, ...]:
    """``PlainDDPG.update``'s arguments from a TorchRL batch: observation, goal, action, reward,
    next observation, next goal, terminated."""
    return (
        batch[keys.OBSERVATION],
        batch[keys.GOAL],
        batch[keys.ACTION],
        batch["next", keys.REWARD],
        batch["next", keys.OBSERVATION],
        batch["next", keys.GOAL],
        batch["next", "terminated"],
    )


def time_ms(fn, repeats: int, warmup: int = 3) -> float:
    """The median milliseconds of ``fn()`` over ``repeats`` calls, with Python's cyclic garbage
    collector off, as ``timeit`` runs: otherwise the garbage one variant leaves is collected on
    the next one's clock (a probe: just after TorchRL's ``DDPGLoss.forward`` route, goalmap's
    update over plain PyTorch's ranged 0.86x-1.43x with the collector on, 0.98x-1.05x off)."""
    for _ in range(warmup):
        fn()
    gc.collect()
    gc.disable()
    try:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t0) * 1000)
    finally:
        gc.enable()
    return statistics.median(times)


def update_times(task: str, repeats: int, batch_size: int = 256, rounds: int = 21) -> dict:
    """Milliseconds per update, as the training loop runs them: cycles of 40 updates and one
    target update, divided by 40 — for torchrl_goalmap, TorchRL's own ``DDPGLoss.forward`` route
    to the same losses, and plain PyTorch. Interleaved in ``rounds`` rounds, every other round in
    reverse order, so that machine drift and order hit all alike: in each round each variant
    runs one warm-up cycle and one timed cycle (under a second), so that a burst of the shared
    machine's load hits few rounds; each variant's median, and every round's times
    (``per_round_ms``: the ratios are taken within rounds). ``repeats``: calls of the timed HER
    sample."""
    env = make_env(task, seed=0)
    batch = env.rollout(batch_size, break_when_any_done=False)
    batch["next", keys.REWARD] = -torch.ones(batch_size, 1)
    recipe = load_recipe(None, [f"env.task={task}"])
    agent = make_agent(env)
    loss = GoalDDPGLoss(agent.actor, agent.critic)
    updater = Updater.from_sections(loss, recipe.optim, recipe.loss)
    obs_dim, goal_dim = batch[keys.OBSERVATION].shape[-1], batch[keys.GOAL].shape[-1]
    plain = PlainDDPG(obs_dim, goal_dim, batch[keys.ACTION].shape[-1])
    # the same with Adam's multi-tensor and fused implementations (CPU Adam's default loops over
    # the tensors; torchrl_goalmap uses fused, train_policy.adam_implementation), and the losses
    # under torch.compile (with fused Adam)
    act_dim = batch[keys.ACTION].shape[-1]
    plain_foreach = PlainDDPG(obs_dim, goal_dim, act_dim, foreach=True)
    plain_fused = PlainDDPG(obs_dim, goal_dim, act_dim, fused=True)
    # and with in-place ReLUs, as goalmap's networks
    plain_same_ops = PlainDDPG(obs_dim, goal_dim, act_dim, fused=True, inplace_relu=True)
    plain_compiled = PlainDDPG(obs_dim, goal_dim, act_dim, fused=True, compile=True)
    # and with each of goalmap's choices: one fused Adam for both networks, one backward
    plain_as_goalmap = PlainDDPG(
        obs_dim,
        goal_dim,
        act_dim,
        fused=True,
        inplace_relu=True,
        one_adam=True,
        inplace_arith=True,
    )
    t = plain_inputs(batch)
    cycle = 40

    def goalmap_cycle():
        for _ in range(cycle):
            updater.update(batch)
        updater.update_targets()

    # TorchRL's route trains networks of its own, so that each variant's networks see as many
    # updates: trained on this one batch, networks pass through phases where an update runs
    # slower (denormals), and networks that saw more updates would be timed in another phase
    trl_agent = make_agent(env)
    trl_loss = GoalDDPGLoss(trl_agent.actor, trl_agent.critic)
    trl_updater = Updater.from_sections(trl_loss, recipe.optim, recipe.loss)

    def torchrl_loss_cycle():
        for _ in range(cycle):
            out = DDPGLoss.forward(trl_loss, batch)
            (out["loss_actor"] + out["loss_value"]).backward()
            trl_updater.optim.step()
            trl_updater.optim.zero_grad(set_to_none=True)
        trl_updater.update_targets()

    def plain_cycle(impl=plain):
        for _ in range(cycle):
            impl.update(*t)
        impl.polyak()

    # goalmap runs between its two closest plain variants, seconds apart in every round (a
    # round of all eight lasts ~10 s; the shared machine's load changes within that)
    variants = {
        "torchrl_ddpg_loss": torchrl_loss_cycle,
        "plain_torch": plain_cycle,
        "plain_torch_foreach_adam": lambda: plain_cycle(plain_foreach),
        "plain_torch_fused_adam": lambda: plain_cycle(plain_fused),
        "plain_torch_compiled_fused_adam": lambda: plain_cycle(plain_compiled),
        "plain_torch_fused_adam_inplace_relu": lambda: plain_cycle(plain_same_ops),
        "goalmap": goalmap_cycle,
        "plain_torch_as_goalmap": lambda: plain_cycle(plain_as_goalmap),
    }
    # the compiled graph computes the eager losses (checked here, where it is compiled anyway:
    # a cold inductor cache makes this compilation the costliest step of a test)
    copy_weights(plain_fused, plain_compiled)
    t0 = time.perf_counter()
    compiled = plain_compiled.losses(*t)  # compiles the forward
    plain_compiled.update(*t)  # and the backward: compile_s covers both
    compile_s = time.perf_counter() - t0
    for c, e in zip(compiled, plain_fused.losses(*t), strict=True):
        torch.testing.assert_close(c, e)
    out = {name: [] for name in variants}
    cycles = 1  # per round: short rounds, so that a burst of load hits few of them
    for i in range(rounds):
        for name in list(variants) if i % 2 == 0 else list(variants)[::-1]:
            out[name].append(time_ms(variants[name], cycles, warmup=1) / cycle)
    rb = make_her_buffer(100_000, batch_size)
    rb.extend(env.rollout(5000, break_when_any_done=False).reshape(-1))
    rb.sample()
    return {k: statistics.median(v) for k, v in out.items()} | {
        f"her_sample_{batch_size}": time_ms(rb.sample, repeats),
        "compile_s": compile_s,
        "per_round_ms": out,
    }


def training_loop(task: str, steps: int, workers: int, envs: int) -> dict:
    """Env steps per second of the whole training loop (collection + 40 updates of batch 1024
    per 200 steps, the Push recipe's cycle), evaluation off: sync and async collectors with one
    env per worker, and sync with ``envs`` envs per worker (2: the recipes' layout)."""
    import torch

    from torchrl_goalmap.workflows.train import train_policy

    out = {}
    runs = [("sync", 1), ("async", 1)] + ([("sync", envs)] if envs > 1 else [])
    for mode, k in runs:
        frames = 100 * workers * k if mode == "sync" else 100 * k
        recipe = load_recipe(
            None,
            [
                f"env.task={task}",
                f"collector.workers={workers}",
                f"collector.envs_per_worker={k}",
                f"collector.frames_per_batch={frames}",
                f"optim.updates_per_batch={frames // 5}",
                "buffer.batch_size=1024",
                f"collector.total_frames={steps}",
                "evaluation.every_frames=0",
                "evaluation.train_episodes=1",
                "evaluation.goal_pairs_episodes=0",
                "buffer.size=100000",
                f"collector.kind={mode}",
            ],
        )
        result = train_policy(recipe, progress=False)
        name = mode if k == 1 else f"{mode}_{k}_envs_per_worker"
        out[name] = result.env_steps / result.wall_time_s
        out[f"{name}_learner_threads"] = torch.get_num_threads()  # the run's last share
    return out


def _round_ratio(updates: dict, a: str, b: str) -> float:
    """The median over rounds of ``a``'s time over ``b``'s in the same round."""
    per_round = updates["per_round_ms"]
    return statistics.median(x / y for x, y in zip(per_round[a], per_round[b], strict=True))


def _update_row(updates: dict, batch_size: int, threads: int) -> dict:
    # goalmap's time over plain PyTorch's as one writes it (default Adam), over plain PyTorch
    # with the Adam implementation goalmap uses (fused), over plain PyTorch with fused Adam and
    # in-place ReLUs, as goalmap's networks (an Adam and a backward per network), and over plain
    # PyTorch with every one of goalmap's choices (one fused Adam, one backward: the same
    # operations). Medians of the in-round ratios (results before 2026-12-15: the ratio of the
    # two medians; the last two ratios are newer).
    ratios = {
        "goalmap_over_plain_torch": _round_ratio(updates, "goalmap", "plain_torch"),
        "goalmap_over_plain_torch_same_adam": _round_ratio(
            updates, "goalmap", "plain_torch_fused_adam"
        ),
        "goalmap_over_plain_torch_same_ops": _round_ratio(
            updates, "goalmap", "plain_torch_fused_adam_inplace_relu"
        ),
        "goalmap_over_plain_torch_as_goalmap": _round_ratio(
            updates, "goalmap", "plain_torch_as_goalmap"
        ),
        # the fastest round's over the fastest round's: the shared machine's load only
        # ever slows a cycle down, so each variant's minimum is its least disturbed time
        "goalmap_over_plain_torch_as_goalmap_fastest_rounds": min(
            updates["per_round_ms"]["goalmap"]
        )
        / min(updates["per_round_ms"]["plain_torch_as_goalmap"]),
    }
    return {
        **updates,
        **ratios,
        "batch_size": batch_size,
        "torch_threads": threads,
        "measured_as": f"cycles of 40 updates (batch {batch_size}) + 1 target update, / 40; "
        f"{len(updates['per_round_ms']['goalmap'])} interleaved rounds",
    }


def plot(result: dict) -> None:
    """throughput.png from a throughput.json result (``--replot`` redraws a committed one)."""
    collect, updates = result["collect_steps_per_s"], result["update_ms"]
    raw, w = collect["raw_gymnasium"], collect["workers"]
    by_k = collect["by_envs_per_worker"]
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    names = ["raw\ngymnasium\n(1 core)", "training\npath\n1 worker"] + [
        f"{w} workers\nx {kk} envs" for kk in by_k
    ]
    heights = [raw, collect["training_path_1_worker_1_env"]] + [
        v["steps_per_s"] for v in by_k.values()
    ]
    k = collect["envs_per_worker"]
    if "raw_gymnasium_concurrent" in collect:  # older results lack these
        names.insert(1, f"raw x {w}\nat once")
        heights.insert(1, sum(collect["raw_gymnasium_concurrent"]))
        in_turn = collect.get(f"raw_goalmap_env_{k}_envs_in_turn_one_model")
        names.insert(
            2,
            f"goalmap's env,\n{k} in turn,\none model\n(1 core)"
            if in_turn
            else f"raw, {k} envs\nin turn\n(1 core)",
        )
        heights.insert(2, in_turn or collect[f"raw_gymnasium_{k}_envs_in_turn"])
    if "raw_goalmap_env" in collect:  # older results lack it
        names.insert(1, "goalmap's\nenv, raw\n(1 core)")
        heights.insert(1, collect["raw_goalmap_env"])
    if "training_path_own_models" in collect:  # older results lack it
        names.append(f"{w} workers\nx {collect['envs_per_worker']} envs,\na model\nper env")
        heights.append(collect["training_path_own_models"])
    axes[0].bar(names, heights)
    axes[0].axhline(raw * w, color="k", ls="--", lw=1, label=f"raw x {w} cores")
    axes[0].legend()
    axes[0].set_ylabel(f"{result['task']} steps/s")
    bars = {
        "plain_torch": "plain\nPyTorch",
        "plain_torch_foreach_adam": "plain\nforeach\nAdam",
        "plain_torch_fused_adam": "plain\nfused\nAdam",
        "plain_torch_fused_adam_inplace_relu": "plain\nfused Adam,\nin-place\nReLU",
        "plain_torch_compiled_fused_adam": "plain\ncompiled,\nfused Adam",
        "plain_torch_as_goalmap": "plain, every\ngoalmap\nchoice",
        "torchrl_ddpg_loss": "TorchRL\nDDPGLoss\n.forward",
        "goalmap": "torchrl_\ngoalmap",
    }
    bars = {label: updates[key] for key, label in bars.items() if key in updates}  # older: fewer
    axes[1].bar(list(bars), list(bars.values()))
    axes[1].set_ylabel(
        f"one DDPG update, batch {updates['batch_size']}, {updates['torch_threads']} threads (ms)"
    )
    for ax in axes:
        ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / "throughput.png", dpi=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="FetchPush-v4")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--envs-per-worker",
        default="2,8,32,64",
        help="comma list of envs per worker; the last is the headline",
    )
    parser.add_argument(
        "--episodes-per-batch",
        type=int,
        default=1,
        help="episodes per env in each collected batch (a sync point each)",
    )
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument(
        "--rounds",
        type=int,
        default=5,
        help="raw / training path / raw rounds for the headline ratio (median)",
    )
    parser.add_argument(
        "--update-rounds",
        type=int,
        default=21,
        help="interleaved rounds of the update timings (ratios: in-round median)",
    )
    parser.add_argument(
        "--replot",
        action="store_true",
        help="only redraw throughput.png from the committed throughput.json",
    )
    args = parser.parse_args(argv)
    if args.replot:
        plot(json.loads((RESULTS / "throughput.json").read_text()))
        return 0
    torch.manual_seed(0)
    np.random.seed(0)
    w = args.workers
    ks = [int(k) for k in str(args.envs_per_worker).split(",")]
    k = ks[-1]

    # The headline pair, in rounds: a raw loop just before and just after each training-path run,
    # the ratio taken within the round and its median over rounds. The machine's speed drifts
    # (a shared VM: one earlier run's raw loop fell from 1,192 to 641 steps/s between its start
    # and end), so only measurements seconds apart are compared.
    # Also in each round, the same collector with a MuJoCo model per env (collector.share_model=
    # false): what sharing one model per worker gains, in the same rounds (order alternating);
    # and a raw loop of the env as torchrl_goalmap makes it (the same simulator, its joints
    # read by address), just inside each plain raw loop: against it, the ratio is what TorchRL,
    # the vector env and the policy cost, with the readout's gain taken out.
    rounds = []
    for i in range(args.rounds):
        before = raw_gymnasium(args.task, args.steps)
        same_before = raw_gymnasium(args.task, args.steps, goalmap_readout=True)
        paths = {}
        for share in (True, False) if i % 2 == 0 else (False, True):
            paths[share] = training_path(
                args.task, args.steps, w, k, args.episodes_per_batch, share_model=share
            )
        same_after = raw_gymnasium(args.task, args.steps, goalmap_readout=True)
        after = raw_gymnasium(args.task, args.steps)
        raw_round, same_round = (before + after) / 2, (same_before + same_after) / 2
        rounds.append(
            {
                "raw_before": before,
                "training_path": paths[True],
                "raw_after": after,
                "ratio_per_core_to_raw": paths[True] / w / raw_round,
                "training_path_own_models": paths[False],
                "ratio_per_core_to_raw_own_models": paths[False] / w / raw_round,
                "raw_goalmap_env_before_after": [same_before, same_after],
                "ratio_per_core_to_raw_goalmap_env": paths[True] / w / same_round,
            }
        )
    ratio = statistics.median(r["ratio_per_core_to_raw"] for r in rounds)
    middle = min(rounds, key=lambda r: abs(r["ratio_per_core_to_raw"] - ratio))  # the median round
    raw_before, vector, raw_after = (
        middle["raw_before"],
        middle["training_path"],
        middle["raw_after"],
    )
    raw = (raw_before + raw_after) / 2
    single = training_path(args.task, args.steps, 1)
    by_k = {
        kk: training_path(args.task, args.steps, w, kk, args.episodes_per_batch) for kk in ks[:-1]
    }
    by_k[k] = vector
    concurrent = raw_gymnasium_concurrent(args.task, args.steps, w) if w > 1 else None
    raw_k = raw_gymnasium(args.task, args.steps, k, goalmap_readout=True, share_model=True)
    loop = training_loop(args.task, args.steps, w, ks[0]) if w > 1 else None
    # the recipes' update (batch 1024, the learner on every core), and batch 256 on one thread
    cores = os.cpu_count() or 1
    torch.set_num_threads(cores)
    updates = update_times(args.task, args.repeats, 1024, args.update_rounds)
    torch.set_num_threads(1)
    updates_256 = update_times(args.task, args.repeats, 256, args.update_rounds)
    torch.set_num_threads(cores)
    collect = {
        "raw_gymnasium": raw,
        "training_path": vector,
        "workers": w,
        "envs_per_worker": k,
        "training_path_per_worker": vector / w,
        "ratio_per_core_to_raw": ratio,
        "ratio_per_core_to_raw_own_models": statistics.median(
            r["ratio_per_core_to_raw_own_models"] for r in rounds
        ),
        "raw_goalmap_env": statistics.mean(middle["raw_goalmap_env_before_after"]),
        "ratio_per_core_to_raw_goalmap_env": statistics.median(
            r["ratio_per_core_to_raw_goalmap_env"] for r in rounds
        ),
        "training_path_own_models": middle["training_path_own_models"],
        "raw_gymnasium_before_after": [raw_before, raw_after],
        "rounds": rounds,
        "by_envs_per_worker": {
            str(kk): {"steps_per_s": v, "ratio_per_core_to_raw": v / w / raw}
            for kk, v in by_k.items()
        },
        "training_path_1_worker_1_env": single,
        "episodes_per_env_per_batch": args.episodes_per_batch,
    }
    collect |= {
        f"raw_goalmap_env_{k}_envs_in_turn_one_model": raw_k,
        "ratio_per_core_to_raw_goalmap_envs_in_turn": vector / w / raw_k,
    }
    if concurrent:
        per_core = statistics.mean(concurrent)
        collect |= {
            "raw_gymnasium_concurrent_per_core": per_core,
            "raw_gymnasium_concurrent": concurrent,
            "ratio_per_core_to_raw_concurrent": vector / w / per_core,
        }
    path = write_json(
        "throughput.json",
        {
            "command": "python benchmarks/throughput.py "
            + " ".join(sys.argv[1:] if argv is None else argv),
            "task": args.task,
            "steps": args.steps,
            "collect_steps_per_s": collect,
            "update_ms": {
                **_update_row(updates, 1024, cores),
                "batch_256_1_thread": _update_row(updates_256, 256, 1),
            },
            "training_loop_steps_per_s": loop,
        },
    )
    plot(json.loads(path.read_text()))
    print(f"wrote {path}")
    print(collect, updates, loop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
