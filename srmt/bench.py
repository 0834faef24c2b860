"""Benchmarks (not tests): ``srmt bench env`` steps our engine and the real pogema on the same
configurations and prints agent-steps per second for both and their ratio."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from .envs import GridEnv, make_layout, random_obstacles, random_starts_goals
from .envs.layout import lifelong_goal_sequences
from .tasks.bottleneck import bottleneck_layout


@dataclass(frozen=True)
class EnvBenchConfig:
    name: str
    collision_system: str
    on_target: str
    obs_radius: int
    batch: int  # our side's number of environments
    size: int = 32  # random maps: side length
    agents: int = 64  # random maps: agents


# Every benchmark reports the best of three windows. A shared host's speed drifts within minutes: the
# 128-agent soft r=7 engine step on one thread ran 476k agent-steps/s idle and 710k a minute later
# beside a busy loop (2026-12-17). The best window is the code's speed; a steady competitor, like
# ``--load``, slows every window alike, so it still shows.
WINDOWS = 3

ENV_BENCHES = (
    EnvBenchConfig("bottleneck-L20 (2 agents, r=2, block_both, finish)", "block_both", "finish", 2, 1024),
    EnvBenchConfig("random-32x32-d0.3 (64 agents, r=5, soft, restart)", "soft", "restart", 5, 64),
    EnvBenchConfig("random-64x64-d0.3 (128 agents, r=7, soft, restart)", "soft", "restart", 7, 32, 64, 128),
    EnvBenchConfig("random-64x64-d0.3 (128 agents, r=7, priority, restart)", "priority", "restart", 7, 32, 64, 128),
)


def _layout(cfg: EnvBenchConfig, seed: int, steps: int):
    if cfg.on_target == "finish":
        return bottleneck_layout(20, seed, max_episode_steps=steps)
    obstacles = random_obstacles(cfg.size, cfg.size, 0.3, seed)
    starts, goals = random_starts_goals(obstacles, cfg.agents, seed)
    return make_layout(obstacles, starts, lifelong_goal_sequences(obstacles, goals, seed, steps + 1), steps)


def _pogema_config(cfg: EnvBenchConfig, layout, seed: int):
    from pogema import GridConfig

    goals = layout.goals[:, 0].tolist() if cfg.on_target != "restart" else None
    kwargs = dict(agents_xy=layout.starts.tolist(), targets_xy=goals) if goals else dict(num_agents=cfg.agents)
    return GridConfig(
        map=layout.obstacles.astype(int).tolist(),
        obs_radius=cfg.obs_radius,
        collision_system=cfg.collision_system,
        on_target=cfg.on_target,
        max_episode_steps=layout.max_episode_steps,
        seed=seed,
        **kwargs,
    )


def bench_ours(cfg: EnvBenchConfig, seconds: float, device: str = "cpu", steps: int = 128) -> float:
    env = GridEnv(
        [_layout(cfg, seed, steps) for seed in range(cfg.batch)],
        obs_radius=cfg.obs_radius,
        collision_system=cfg.collision_system,
        on_target=cfg.on_target,
        device=device,
    )
    env.reset()
    gen = torch.Generator(device=device).manual_seed(0)

    def step():
        env.step(torch.randint(0, 5, (env.B, env.N), generator=gen, device=device))

    rate = calls_per_second(step, seconds, warmup=5, windows=WINDOWS)
    if device != "cpu":
        torch.cuda.synchronize()
    return rate * env.B * env.N


def bench_pogema(cfg: EnvBenchConfig, seconds: float, steps: int = 128) -> float | None:
    try:
        from pogema import pogema_v0
    except ImportError:
        return None
    layout = _layout(cfg, 0, steps)
    env = pogema_v0(grid_config=_pogema_config(cfg, layout, 0))
    env.reset()
    rng = np.random.default_rng(0)
    n_agents = layout.num_agents

    def step():
        _, _, term, trunc, _ = env.step(rng.integers(0, 5, size=n_agents).tolist())
        if all(term) or all(trunc):
            env.reset()

    return calls_per_second(step, seconds, warmup=0, windows=WINDOWS) * n_agents


def random_run(env: GridEnv, steps: int, seed: int) -> Iterator[GridEnv]:
    """``env`` reset with ``seed``, then ``steps`` steps of uniformly random actions from a generator seeded
    with ``seed``: yields the engine after the reset and after every step (benchmarks and recordings)."""
    env.reset(seed=seed)
    gen = torch.Generator(device=env.device).manual_seed(seed)
    yield env
    for _ in range(steps):
        env.step(torch.randint(0, 5, (env.B, env.N), generator=gen, device=env.device))
        yield env


def resident_mb() -> float | None:
    """This process's resident memory now, in MB (None where /proc is missing)."""
    import os

    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return None


def peak_resident_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KB


def _header(bench: str, device: str, load: int, **extra) -> dict:
    """What every ``--json`` result starts with: the conditions of the measurement."""
    import os

    return {"bench": bench, "device": device, "torch_threads": torch.get_num_threads(), "load": load,
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "(unset)"), "windows": WINDOWS, **extra}  # fmt: skip


def run_env_bench(seconds: float = 3.0, device: str = "cpu", as_json: bool = False, load: int = 0) -> list[dict]:
    results = []
    for cfg in ENV_BENCHES:
        ours = bench_ours(cfg, seconds, device)
        ref = bench_pogema(cfg, seconds)
        row = {
            "config": cfg.name,
            "batch": cfg.batch,
            "srmt_agent_steps_per_s": round(ours),
            "pogema_agent_steps_per_s": None if ref is None else round(ref),
            "ratio": None if ref is None else round(ours / ref, 1),
        }
        results.append(row)
        if not as_json:
            ref_s = "pogema not installed" if ref is None else f"pogema {ref:>12,.0f}   ratio {ours / ref:6.1f}x"
            print(f"{cfg.name:<55} srmt(B={cfg.batch}) {ours:>12,.0f}   {ref_s}", flush=True)
    if as_json:
        print(json.dumps({**_header("env", device, load, peak_rss_mb=round(peak_resident_mb())), "results": results}))
    return results


def calls_per_second(fn, seconds: float, warmup: int = 1, windows: int = 1) -> float:
    """How often ``fn()`` runs per second, measured for about ``seconds`` after ``warmup`` calls: the
    best rate of ``windows`` equal, consecutive windows (see ``WINDOWS``)."""
    for _ in range(warmup):
        fn()
    best = 0.0
    for _ in range(windows):
        n, start = 0, time.perf_counter()
        while n == 0 or time.perf_counter() - start < seconds / windows:
            fn()
            n += 1
        best = max(best, n / (time.perf_counter() - start))
    return best


def _fwd_bwd(policy, obs, actions, state, reset, active) -> None:
    logp, ent, value = policy.evaluate(obs, actions, state, reset, active)
    (logp.mean() + ent.mean() + value.mean()).backward()


def run_model_bench(
    seconds: float = 2.0,
    envs: int = 256,
    steps: int = 8,
    device: str = "cpu",
    as_json: bool = False,
    load: int = 0,
    cores: tuple[str, ...] | None = None,
) -> list[dict]:
    """Forward + backward of ``ActorCritic.evaluate`` over (steps, envs, 2 agents) per core, bottleneck
    size: training-side agent-steps per second of the model alone."""
    from .models import CORES, ActorCritic, ModelConfig

    results = []
    for core in cores or tuple(CORES):
        torch.manual_seed(0)
        policy = ActorCritic(ModelConfig(core=core)).to(device)
        obs = torch.randn(steps, envs, 2, 3, 5, 5, device=device)
        actions = torch.randint(0, 5, (steps, envs, 2), device=device)
        reset = torch.zeros(steps, envs, 2, dtype=torch.bool, device=device)
        active = torch.ones_like(reset)
        state = policy.initial_state(envs, 2, device)

        rate = (
            steps
            * envs
            * 2
            * calls_per_second(
                lambda p=policy, o=obs, a=actions, s=state, r=reset, act=active: _fwd_bwd(p, o, a, s, r, act),
                seconds,
                windows=WINDOWS,
            )
        )
        results.append({"core": core, "fwd_bwd_agent_steps_per_s": round(rate)})
        if not as_json:
            print(f"{core:<10} forward+backward {rate:>12,.0f} agent-steps/s", flush=True)
    if as_json:
        print(json.dumps({**_header("models", device, load, envs=envs, steps=steps), "results": results}))
    return results


def run_train_bench(
    seconds: float = 10.0,
    preset_name: str = "bottleneck-sparse",
    device: str = "cpu",
    as_json: bool = False,
    load: int = 0,
    cores: tuple[str, ...] | None = None,
    threads: int = 0,
) -> list[dict]:
    """End-to-end training agent-steps per second (rollout + update) of every core on a preset, with
    ``threads`` as the trainer's thread setting (0: adapt to the load)."""
    import tempfile
    from dataclasses import replace

    from .config import preset
    from .models import CORES
    from .training import make_run

    results = []
    for core in cores or tuple(CORES):
        base = preset(preset_name)
        # the trainer sets its own thread count: it must get the bench's
        cfg = replace(base, device=device, eval_every=0, threads=threads, model=replace(base.model, core=core))
        if cfg.algo == "imitation":  # an update is a whole round: a quarter-round keeps the bench to minutes,
            cfg = replace(cfg, rollout=min(cfg.rollout, 32))  # and labelling and training scale with its steps
        with tempfile.TemporaryDirectory() as tmp:
            trainer = make_run(cfg, tmp, progress=False)
            for _ in range(2):
                trainer.update_once()
            before = resident_mb()
            rate = trainer.steps_per_update * calls_per_second(trainer.update_once, seconds, warmup=0, windows=WINDOWS)
            after = resident_mb()
        growth = None if before is None else round(after - before, 1)
        results.append({"core": core, "train_agent_steps_per_s": round(rate), "rss_growth_mb": growth,
                        "peak_rss_mb": round(peak_resident_mb())})  # fmt: skip
        if not as_json:
            grew = "" if growth is None else f", {growth:+.1f} MB while measuring"
            print(f"{core:<10} training (rollout + update) {rate:>10,.0f} agent-steps/s   resident memory: peak "
                  f"{peak_resident_mb():,.0f} MB{grew}", flush=True)  # fmt: skip
    if as_json:
        print(json.dumps({**_header("train", device, load, preset=preset_name), "results": results}))
    return results


PLANNER_OBSERVATIONS = ("pogema", "srmt", "follower-plain", "follower")


def run_planner_bench(seconds: float = 3.0, device: str = "cpu", as_json: bool = False, load: int = 0,
                      envs: int = 32, agents: int = 64) -> list[dict]:  # fmt: skip
    """The lifelong training engine (``envs`` training mazes x ``agents``, soft, restart, radius 5) stepped
    under random actions with each observation: what Follower's planner costs per step beside POGEMA's
    plain observation and SRMT's shortest paths. ``planner_update`` is the planner's update alone."""
    from .tasks.lifelong import lifelong_train_env

    results = []
    for observation in PLANNER_OBSERVATIONS:
        env = lifelong_train_env(envs, agents=agents, observation=observation, reward="follower", seed=0,
                                 device=device)  # fmt: skip
        env.reset(seed=0)
        gen = torch.Generator(device=device).manual_seed(0)

        def step(env=env, gen=gen):
            env.step(torch.randint(0, 5, (env.B, env.N), generator=gen, device=device))

        rate = calls_per_second(step, seconds, warmup=5, windows=WINDOWS) * env.B * env.N
        row = {"observation": observation, "engine_agent_steps_per_s": round(rate)}
        if env.planner is not None:
            plan = calls_per_second(env.planner.update, seconds, warmup=2, windows=WINDOWS) * env.B * env.N
            row["planner_update_agent_steps_per_s"] = round(plan)
            row["planner_us_per_agent_step"] = round(1e6 / plan, 2)
        results.append(row)
        if not as_json:
            extra = ""
            if env.planner is not None:
                extra = (f"   planner alone {row['planner_update_agent_steps_per_s']:>10,} agent-steps/s "
                         f"({row['planner_us_per_agent_step']} us each)")  # fmt: skip
            print(f"{observation:<16} engine step {rate:>10,.0f} agent-steps/s{extra}", flush=True)
    if as_json:
        print(json.dumps({**_header("planner", device, load, envs=envs, agents=agents), "results": results}))
    return results


def run_torchrl_bench(seconds: float = 10.0, device: str = "cpu", as_json: bool = False, load: int = 0) -> list[dict]:
    """IPPO through TorchRL (its collector, GAE and clipped loss over ``SrmtTorchRLEnv``) beside srmt's own
    trainer on the same task and network: the Bottleneck, 64 environments x 2 agents x 8 steps per update,
    the Empty core, agent-steps per second of rollout + update."""
    import tempfile
    from dataclasses import replace

    from .config import preset
    from .integrations.torchrl_ippo import train as torchrl_train
    from .training import make_run

    cfg = preset("bottleneck-directional")
    cfg = replace(cfg, device=device, eval_every=0, num_envs=64, minibatches=1, model=replace(cfg.model, core="empty"))
    with tempfile.TemporaryDirectory() as tmp:
        trainer = make_run(cfg, tmp, progress=False)
        trainer.update_once()
        ours = trainer.steps_per_update * calls_per_second(trainer.update_once, seconds, warmup=0, windows=WINDOWS)
    frames = max(1, int(ours * seconds))  # about as long as our side took
    _, theirs = torchrl_train(frames, envs=64, log=lambda line: None)
    rows = [{"trainer": "srmt", "train_agent_steps_per_s": round(ours)},
            {"trainer": "torchrl-ippo", "train_agent_steps_per_s": round(theirs)}]  # fmt: skip
    if as_json:
        print(json.dumps({**_header("torchrl", device, load), "results": rows}))
    else:
        for row in rows:
            print(
                f"{row['trainer']:<14} training (rollout + update) {row['train_agent_steps_per_s']:>10,} agent-steps/s"
            )
    return rows


def run_expert_bench(seconds: float = 3.0, device: str = "cpu", as_json: bool = False, load: int = 0,
                     envs: int = 16, agents: int = 64) -> list[dict]:  # fmt: skip
    """PIBT's labels per second on the lifelong training mazes (``envs`` x ``agents``, soft, restart): every
    agent's move planned once per engine step, by pibt.c and by the Python reference. Only the planning is
    timed; the engine steps with the planned moves in between, so goals and congestion evolve as in an
    imitation round."""
    from .scripted import PIBT
    from .tasks.lifelong import lifelong_train_env

    results = []
    for native in (True, False):
        env = lifelong_train_env(envs, agents=agents, reward="follower", seed=0, device=device)
        env.reset(seed=0)
        expert = PIBT(env, torch.arange(envs), native=native)
        env.step(expert.actions())  # warm-up: the first goals' distance fields
        best = 0.0
        for _ in range(WINDOWS):
            planned, spent = 0, 0.0
            while planned == 0 or spent < seconds / WINDOWS:
                start = time.perf_counter()
                actions = expert.actions()
                spent += time.perf_counter() - start
                planned += 1
                env.step(actions)
            best = max(best, planned * envs * agents / spent)
        row = {"expert": "pibt-c" if native else "pibt-python", "labelled_agent_steps_per_s": round(best)}
        results.append(row)
        if not as_json:
            print(f"{row['expert']:<12} labels {best:>12,.0f} agent-steps/s ({envs} x {agents} agents)", flush=True)
    if as_json:
        print(json.dumps({**_header("expert", device, load, envs=envs, agents=agents), "results": results}))
    return results
