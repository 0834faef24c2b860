"""Runs policies and scripted baselines for one episode per test case, batched, on our engine or on
the real ``pogema`` package, and turns the outcomes into pogema-toolbox style records."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from ..envs.grid import GridEnv
from ..episodes import EpisodeTracker
from ..models.config import policy_observation
from ..models.policy import NUM_ACTIONS, ActorCritic
from ..tasks import case_layout, eval_env, get_task
from ..threads import adapt_threads
from .baselines import SCRIPTED_NAMES
from .sampling import gumbel_noise
from .suites import Case

METRIC_KEYS = ("CSR", "ISR", "SoC", "makespan", "ep_length", "SoC_ref", "throughput")
LIFELONG_METRIC_KEYS = ("avg_throughput",)


def metric_keys(env: GridEnv) -> tuple[str, ...]:
    return LIFELONG_METRIC_KEYS if env.on_target == "restart" else METRIC_KEYS


# act(obs, state, reset, active, step) -> (actions (B, N), new state)
ActFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, int], tuple[torch.Tensor, torch.Tensor]]


def episode_seed(case: Case, torch_seed: int = 0) -> int:
    """The per-episode sampling seed of a test case (the reference fixes one per episode)."""
    salt = get_task(case.task).episode_salt(case)
    return (torch_seed * 1_000_003 + case.length * 1009 + case.seed + salt) % 2**31


def policy_act_fn(policy: ActorCritic, greedy: bool, seeds: torch.Tensor | None = None) -> ActFn:
    """Greedy actions, or samples driven by each episode's own stream (``seeds`` (B,)). A policy that
    samples more than its action per step (MAMBA's posterior) says how many values it needs per agent
    (``noise_per_agent``); the first NUM_ACTIONS of them are the same for every policy."""
    policy.eval()
    width = getattr(policy, "noise_per_agent", NUM_ACTIONS)

    def act(obs, state, reset, active, step):
        noise = None if greedy else gumbel_noise(seeds, step, obs.shape[1], width).to(obs.device)
        out = policy.act(obs, state, reset, active, greedy=greedy, gumbel=noise)
        return out.action, out.state

    return act


SCRIPTED_OBSERVATION = {"pibt-follower": "follower"}  # what the engine must compute for a scripted baseline


def engine_observation(policy: torch.nn.Module | None, scripted: str | None = None) -> str:
    """What the engine must show: what the policy was built for, or what the scripted baseline reads."""
    return policy_observation(policy) if policy is not None else SCRIPTED_OBSERVATION.get(scripted or "", "srmt")


def shielded_act_fn(policy: ActorCritic, env: GridEnv, greedy: bool, seeds: torch.Tensor) -> ActFn:
    """CS-PIBT (Veerapaneni et al., ICRA 2025): the policy ranks its five moves and PIBT carries the
    rankings out, agents in PIBT's priority order taking their best-ranked free cell and pushing the
    agents in the way, so no two collide and none waits behind a conflict. The ranking is a draw without
    replacement from the policy's distribution (its log-probabilities plus the episode's Gumbel noise,
    whose first is the action ``policy_act_fn`` samples) or, ``greedy``, by probability. Not decentralised:
    the shield sees every agent's ranking and priority."""
    from ..scripted import PIBT

    if not isinstance(policy, ActorCritic):
        raise ValueError(f"shield: needs an actor-critic policy (PPO, imitation), not {type(policy).__name__}")
    policy.eval()
    shield = PIBT(env, seeds, random_ties=False)

    @torch.no_grad()
    def act(obs, state, reset, active, step):
        logits, _, state = policy(obs, state, reset, active)  # (B, N, 5)
        scores = torch.log_softmax(logits.float(), -1)
        if not greedy:  # the noise policy_act_fn draws its action with: its first choice is that action
            scores = scores + gumbel_noise(seeds, step, obs.shape[1], NUM_ACTIONS).to(obs.device)
        return shield.actions(preferences=(-scores).double().cpu().numpy()), state

    return act


def scripted_act_fn(env: GridEnv, name: str, seeds: torch.Tensor) -> ActFn:
    from ..scripted import PIBT, PIBT_VARIANTS, path_following_actions

    if name == "path_following":
        return lambda obs, state, reset, active, step: (path_following_actions(env), state)
    if name in PIBT_VARIANTS:
        planner = PIBT(env, seeds, **PIBT_VARIANTS[name])
        return lambda obs, state, reset, active, step: (planner.actions(), state)
    if name == "random":
        return lambda obs, state, reset, active, step: (gumbel_noise(seeds, step, env.N, NUM_ACTIONS).argmax(-1), state)
    raise ValueError(f"scripted: unknown name {name!r}; valid: {', '.join(SCRIPTED_NAMES)}")


@torch.no_grad()
def run_episodes(env: GridEnv, act: ActFn, state: torch.Tensor, progress=None) -> dict[str, torch.Tensor]:
    """One episode per environment (``env`` built with ``auto_reset=False``). Returns each metric as a
    (B,) tensor, in environment order. ``progress`` (a tqdm bar) counts finished episodes."""
    if env.auto_reset:
        raise ValueError("env: run_episodes needs an engine built with auto_reset=False")
    obs, info = env.reset()
    episodes = EpisodeTracker(env, info)
    step = 0
    while not bool(episodes.recorded.all()):
        adapt_threads()
        actions, state = act(obs, state, episodes.reset, episodes.active, step)
        obs, reward, _, _, info = env.step(actions)
        step += 1
        before = int(episodes.recorded.sum()) if progress is not None else 0
        episodes.after_step(reward, info)
        if progress is not None:
            progress.update(int(episodes.recorded.sum()) - before)
    return {k: episodes.results[k] for k in metric_keys(env)}


def _batches(cases: Sequence[Case], spread: float = 2.0, max_agents: int = 8192) -> list[list[int]]:
    """Case indices grouped by episode limit, each group's longest limit at most ``spread`` times its
    shortest: a batch steps until its longest episode ends, so short episodes must not wait for
    corridors of 1000 cells (nor be padded to them). A batch holds at most ``max_agents`` agents (its
    environments times the most agents of one): the engine's per-agent path fields are canvas-sized,
    so 768 warehouse episodes of up to 192 agents in one batch would need gigabytes."""
    order = sorted(range(len(cases)), key=lambda i: (cases[i].max_steps, cases[i].agents))
    batches: list[list[int]] = []
    widest = 0  # the most agents of one case in the last batch
    for i in order:
        n = cases[i].agents
        fits = batches and cases[i].max_steps <= spread * cases[batches[-1][0]].max_steps
        if fits and max(widest, n) * (len(batches[-1]) + 1) <= max_agents:
            batches[-1].append(i)
            widest = max(widest, n)
        else:
            batches.append([i])
            widest = n
    return batches


def evaluate(
    cases: Sequence[Case],
    policy: ActorCritic | None = None,
    *,
    scripted: str | None = None,
    greedy: bool = False,
    torch_seed: int = 0,
    device: str | torch.device = "cpu",
    observation: str | None = None,
    shield: str | None = None,
    progress=None,
    finished: Callable[[int, dict[str, float]], None] | None = None,
) -> list[dict[str, float]]:
    """Metrics of one episode per case (in the order of ``cases``), for a policy or a scripted baseline.
    ``observation``: what the engine shows (None: what the policy was built for; srmt for scripted ones).
    ``shield``: ``pibt`` carries the policy's choices out through CS-PIBT (``shielded_act_fn``).
    ``progress`` (a tqdm bar) counts finished episodes; ``finished(index, metrics)`` hears of each case
    as its batch ends (so an interrupted evaluation can keep what is done)."""
    observation = observation or engine_observation(policy, scripted)
    out: list[dict[str, float] | None] = [None] * len(cases)
    for ids in _batches(cases):
        batch = [cases[i] for i in ids]
        env = eval_env(batch, observation=observation, device=device)
        seeds = torch.tensor([episode_seed(c, torch_seed) for c in batch], device=device)
        if policy is not None:
            act = shielded_act_fn(policy, env, greedy, seeds) if shield else policy_act_fn(policy, greedy, seeds)
            state = policy.initial_state(env.B, env.N, device)
        else:
            act = scripted_act_fn(env, scripted, seeds)
            state = torch.zeros(env.B, env.N, 0, device=device)
        metrics = run_episodes(env, act, state, progress)
        for k, i in enumerate(ids):
            out[i] = {key: float(value[k]) for key, value in metrics.items()}
            if finished is not None:
                finished(i, out[i])
    return out  # type: ignore[return-value]


def evaluate_policy(policy: ActorCritic, env: GridEnv, greedy: bool, seed: int = 0) -> dict[str, torch.Tensor]:
    """One episode per environment of an existing engine (sampling seeded per environment index)."""
    seeds = torch.arange(env.B, device=env.device) + seed * 1_000_003
    state = policy.initial_state(env.B, env.N, env.device)
    return run_episodes(env, policy_act_fn(policy, greedy, seeds), state)


# ---------------------------------------------------------------------------------------------------
# The same episodes inside the real pogema package


def evaluate_in_pogema(
    cases: Sequence[Case],
    policy: ActorCritic,
    *,
    greedy: bool = False,
    torch_seed: int = 0,
    observation: str | None = None,
    progress=None,
    finished: Callable[[int, dict[str, float]], None] | None = None,
) -> list[dict[str, float]]:
    """Plays each case in a real ``pogema_v0`` environment (``envs/pogema_adapter.play_in_pogema``):
    pogema moves the agents (and, lifelong, draws their next goals) and reports the metrics; our policy
    sees its observation computed from pogema's grid at every step (through a one-environment mirror of
    our engine, so both backends share one observation code, Follower's planner included)."""
    from ..envs.pogema_adapter import play_in_pogema

    observation = observation or policy_observation(policy)
    results = []
    for case in cases:
        layout = case_layout(case)
        act = policy_act_fn(policy, greedy, torch.tensor([episode_seed(case, torch_seed)]))
        state = policy.initial_state(1, len(layout.starts))
        results.append(play_in_pogema(pogema_grid_config(case, layout), act, state, observation))
        if finished is not None:
            finished(len(results) - 1, results[-1])
        if progress is not None:
            progress.update(1)
    return results


def pogema_grid_config(case: Case, layout):
    """The ``GridConfig`` of a test case (``Task.pogema_grid``): the Bottleneck's map, starts and goals; a
    lifelong case's map and environment seed, from which pogema draws the starts and goals ours replicate."""
    from pogema import GridConfig

    return GridConfig(**get_task(case.task).pogema_grid(case, layout))
