"""``srmt sweep``: a grid of training runs (cores x rewards x seeds x regimes), each trained in its own
process, ``jobs`` at a time with the CPU threads split between them, then evaluated on the test
suite. Re-running the same command skips finished runs and resumes killed ones; two sweeps may share
``--work`` and ``--out`` (each run is locked by the sweep that trains it; the other skips it).

Layout: ``--work`` holds the run folders (checkpoints, logs: not for git); ``--out`` holds what is
worth committing: ``records/<run>.json.gz`` (the test-suite records of each finished run, field
``regime`` added), ``summary/<run>.json`` (its numbers; the marker that it is finished),
``best/<run>.pt`` (the policy the records were made with, so that checkpoints can be shipped and
records re-made on another machine), ``progress.md`` (a table of the whole grid) and
``inflight/<run>/``: every few minutes the newest
checkpoint, best policy and log of each running run are parked there, so that a sweep continued on
another machine (from a clone of what was committed) resumes them instead of starting them again.

The external baselines (``--algos qplex,mamba``) join the grid as one more "core" each, named ``qplex``
and ``mamba``: their ``qplex-<reward>`` and ``mamba-small-<reward>`` presets in every regime (the full-size
MAMBA is a GPU configuration); ``paper`` fixes one instance per environment as for PPO, ``crowd`` trains
on the crowds.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

from .config import TrainConfig, preset
from .models.config import ModelConfig, authors_model

# sample-factory's iteration as the authors ran it (their config: batch_size 16384 is one minibatch,
# num_batches_per_epoch 16 of them an iteration): 16,384 environments x 2 agents x 8 steps in 16 minibatches
SF_ITERATION = dict(num_envs=16384, minibatches=16, lr_schedule="kl_adaptive_minibatch")
# Settings changed on a base regime: regime "<base>+<name>[+<name>...]". On authors-net-ours (the ours
# settings on the authors' network, which learns the sparse Bottleneck where authors-net does not) one paper
# setting at a time; on authors-net-sf the instances of the authors' trainer, and then its loss.
ONE_SETTING = {
    "paper-lr": dict(lr=1.3e-4, lr_max=1e-2),  # (the KL rule and its target are the same in both)
    "paper-batch": dict(num_envs=1024, minibatches=1),  # 16,384 samples, one SGD step an update
    "sf-batch": SF_ITERATION,
    "paper-advantages": dict(normalize_advantages=True),
    "paper-entropy": dict(entropy_coef=0.0156),
    "paper-instances": dict(instances="fixed"),
    # their 16 environments each drew one instance of every map: 16 instances per map in all
    "their-instances": dict(instances="fixed", instances_per_map=16),
    # the details of sample-factory's APPO loss and step (TrainConfig.loss), and how it initialises the
    # network (ModelConfig.init; a "model." key changes the model's field)
    "sf-loss": dict(loss="sample-factory"),
    "sf-init": {"model.init": "sample-factory"},
}
PAPER_SETTINGS = ("paper-lr", "paper-batch", "sf-batch", "paper-advantages", "paper-entropy", "paper-instances")
# paper-sf+their-instances: the paper regime as the authors' trainer runs it (its iteration and its
# instances), the one of them that learns the sparse Bottleneck on their network (docs/RESULTS.md)
ONE_SETTING_REGIMES = (*(f"authors-net-ours+{k}" for k in PAPER_SETTINGS), "authors-net-sf+their-instances",
                       "paper-sf+their-instances", "authors-net-sf+their-instances+sf-loss+sf-init",
                       "paper-sf+their-instances+sf-loss+sf-init")  # fmt: skip
REGIMES = ("ours", "paper", "paper-sf", "authors-net", "authors-net-sf", "authors-net-ours", *ONE_SETTING_REGIMES,
           "crowd", "lifelong", "follower", "follower-kickstart", "imitation", "imitation-follower",
           "imitation-follower-ppo", "imitation-follower-kickstart",
           "smoke")  # fmt: skip
LIFELONG_REGIMES = ("lifelong", "follower", "follower-kickstart", "imitation", "imitation-follower",
                    "imitation-follower-ppo", "imitation-follower-kickstart")  # fmt: skip
# Imitation then PPO (docs/RESULTS.md, "Imitation of PIBT, then PPO"): imitation-follower imitates PIBT on
# Follower's observation for 20 rounds (2,621,440 labelled agent-steps), where the pilot's training-map curve
# flattened; imitation-follower-ppo fine-tunes that run's evaluated policy with FollowerLite's PPO for
# 8,192,000 agent-steps, its first 20 updates training the value head alone (the pilot without them fell away
# from the teacher: its first advantages came from an untrained critic).
IMITATION_ROUNDS = 20
FINE_TUNE_STEPS = 8_192_000
CRITIC_WARMUP_UPDATES = 20
# imitation-follower-kickstart: the same fine-tuning with the teacher (PIBT) kept in the loss, its weight falling
# from 1 to 0 over the first half (docs/RESULTS.md, "Keeping the teacher in the loss: kickstarting");
# follower-kickstart: the follower regime's PPO from scratch with the same teacher over the same first
# agent-steps, imitation and fine-tuning in one run.
KICKSTART, KICKSTART_STEPS = 1.0, FINE_TUNE_STEPS // 2
KICKSTARTED = {"follower-kickstart": "follower", "imitation-follower-kickstart": "imitation-follower-ppo"}  # -> base
# regime -> the regime of the run it starts from
FINE_TUNES = {"imitation-follower-ppo": "imitation-follower", "imitation-follower-kickstart": "imitation-follower"}
REGIME_DOCS = {
    "ours": "the bottleneck-<reward> presets (fresh instances, the paper's model as described)",
    "paper": "the bottleneck-<reward>-paper hyper-parameters and the reference code's behaviours: one fixed "
    "instance per environment; for the transformer cores a causal mask, detached memory, no memory reset in training",
    "paper-sf": "the paper regime with sample-factory's iteration, as the authors' trainer runs it: a rollout of "
    "16 x 16,384 samples (16,384 environments x 2 agents x 8 steps) in 16 minibatches, one epoch, the KL-adaptive "
    "rule after every minibatch on its KL before its step",
    "authors-net": "the paper regime on the authors' network (model size authors: their GPT-2 block, first step, "
    "zero history and pool, and their observation, as srmt import-authors maps their checkpoints): our trainer "
    "beside theirs (benchmarks/authors); cores srmt, rmt and empty",
    "authors-net-sf": "the paper-sf regime on the authors' network (as authors-net)",
    "authors-net-ours": "the ours regime on the authors' network (as authors-net): whether their network learns "
    "with our own PPO settings; cores srmt, rmt and empty",
    **{
        name: f"{name.partition('+')[0]} with "
        + ", ".join(f"{k} {v}" for setting in name.split("+")[1:] for k, v in ONE_SETTING[setting].items())
        for name in ONE_SETTING_REGIMES
    },  # fmt: skip
    "crowd": "the crowd-<reward> presets: corridors with 2, 4, 6 and 8 agents, tested on crowd-test",
    "lifelong": "the lifelong-mazes-small preset (64 agents on the POGEMA benchmark's training mazes, reward "
    "follower, no early stop), tested on lifelong-mazes (the 128 validation mazes, 8-64 agents)",
    "follower": "the follower-lite preset (FollowerLite's training: Follower's observation, reward and PPO settings, "
    "64 agents on the training mazes, 20,447,232 agent-steps); core empty is FollowerLite's network "
    "(FollowerLite-ours), the other cores the lifelong size on Follower's observation; tested on lifelong-mazes",
    "follower-kickstart": f"the follower regime with PIBT's cross-entropy in the PPO loss from the first step "
    f"(kickstarting from scratch), its weight falling from {KICKSTART:g} to 0 over the first {KICKSTART_STEPS:,} "
    "agent-steps",
    "imitation": "the imitation-lifelong-mazes preset (imitation of PIBT on the training mazes, 64 agents: behaviour "
    "cloning then DAgger, 60 rounds of 128 steps), tested on lifelong-mazes; its parks leave the aggregate of "
    "labelled rounds behind (a run resumed from one starts a new aggregate)",
    "imitation-follower": f"the imitation regime on Follower's observation (the follower regime's network for "
    f"every core), {IMITATION_ROUNDS} rounds, tested on lifelong-mazes",
    "imitation-follower-ppo": f"FollowerLite's PPO (the follower regime) from the imitation-follower run's "
    f"evaluated policy, {FINE_TUNE_STEPS:,} agent-steps, the value head alone for the first {CRITIC_WARMUP_UPDATES} "
    "updates; needs that run finished (sweep both regimes together: each seed's imitation runs come first)",
    "imitation-follower-kickstart": f"the imitation-follower-ppo regime with PIBT's cross-entropy in the PPO loss "
    f"(kickstarting), its weight falling from {KICKSTART:g} to 0 over the first {KICKSTART_STEPS:,} agent-steps",
    "smoke": "the smoke preset (one agent, a 5-cell corridor): for testing the runner",
}
TRANSFORMER_CORES = ("srmt", "rmt", "attention")
PAPER_REGIMES = ("paper", "paper-sf", "authors-net", "authors-net-sf")  # the bottleneck-<reward>-paper presets,
# one fixed instance per environment
SF_REGIMES = ("paper-sf", "authors-net-sf")
AUTHORS_NET_REGIMES = ("authors-net", "authors-net-sf", "authors-net-ours")  # model size authors (authors_model)
AUTHORS_CORES = ("srmt", "rmt", "empty")  # the cores of the authors' code that srmt import-authors maps
# pseudo-core -> (preset of a reward, smoke preset) of the algorithms that are not PPO
BASELINE_PRESETS = {"qplex": ("qplex-{}", "qplex-smoke"), "mamba": ("mamba-small-{}", "mamba-smoke")}
# The early-stopping rule, the same for every run: stop once the training-map evaluation (sampled,
# 16 maps x 4 seeds) scored CSR 1.0 five times in a row, evaluations being about 410k agent-steps
# apart (50 updates of 8192 in ours, 25 of 16384 in paper): 2M agent-steps of a solved task.
STOP_WHEN_SOLVED = 5
EVAL_EVERY_AGENT_STEPS = 409_600
# Lifelong runs evaluate 8 training mazes x 64 agents at a time, a small batch and slow per agent-step,
# so five times less often.
LIFELONG_EVAL_EVERY_AGENT_STEPS = 2_048_000
# The test suite of each regime, and for the smoke regime (which only tests the runner) the corridor
# lengths of a custom suite instead of the 580 test episodes.
TEST_SUITES = {
    "smoke": ("custom", [3, 5]),
    "crowd": ("crowd-test", None),
    **{regime: ("lifelong-mazes", None) for regime in LIFELONG_REGIMES},
}
TOTAL_STEPS = 20_000_000
# How often the running runs' newest checkpoints are copied into out/inflight: every blob committed
# stays in every clone, so often enough that a lost machine costs at most half an hour of training.
PARK_EVERY_S = 1800.0
PARKED_FILES = ("config.json", "log.jsonl", "sweep_wall_s.json")  # besides the newest checkpoint and best.pt


@dataclass(frozen=True)
class RunSpec:
    regime: str
    reward: str
    core: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.regime}-{self.reward}-{self.core}-s{self.seed}"

    @property
    def algorithm(self) -> str:
        """The method's name in records and tables: the core, and the regime unless it is ours (FollowerLite's
        network trained by us: FollowerLite-ours)."""
        if self.regime == "follower" and self.core == "empty":
            return "FollowerLite-ours"
        return self.core.upper() if self.regime == "ours" else f"{self.core.upper()}-{self.regime}"


def follower_model(core: str) -> ModelConfig:
    """A core at the lifelong size on Follower's observation (its planner's path, radius 3): the
    follower-lifelong preset's network."""
    return replace(preset("follower-lifelong").model, core=core)


def regime_config(spec: RunSpec, total_steps: int | None = None, threads: int = 0) -> TrainConfig:
    """The training config of one run of the grid (``total_steps`` None: the paper's 2e7, or the
    smoke preset's own)."""
    baseline = BASELINE_PRESETS.get(spec.core)  # QPLEX and MAMBA runs are named by a pseudo-core
    if spec.regime == "smoke":
        base = preset(baseline[1] if baseline else "smoke")
        model = base.model if baseline else replace(base.model, core=spec.core)
        return replace(base, seed=spec.seed, threads=threads, total_steps=total_steps or base.total_steps, model=model)
    if spec.regime not in REGIMES:
        raise ValueError(f"regimes: unknown name {spec.regime!r}; valid: {', '.join(REGIMES)}")
    if (spec.regime in LIFELONG_REGIMES) != (spec.reward == "follower"):
        raise ValueError(f"rewards: {spec.reward!r} in the {spec.regime} regime; lifelong runs train with the "
                         "follower reward, and only they do")  # fmt: skip
    if spec.regime in LIFELONG_REGIMES:
        if baseline:
            raise ValueError(f"cores: {spec.core} has no lifelong preset; the {spec.regime} regime trains PPO's cores")
        if spec.regime in KICKSTARTED:  # its base regime with the teacher in the loss, nothing else changed
            cfg = regime_config(replace(spec, regime=KICKSTARTED[spec.regime]), total_steps, threads)
            return replace(cfg, kickstart=KICKSTART, kickstart_steps=KICKSTART_STEPS)
        if spec.regime in ("imitation", "imitation-follower"):  # its own rounds and evaluations (every 5 rounds)
            base = preset("imitation-lifelong-mazes")
            if spec.regime == "imitation-follower":
                base = replace(base, total_steps=base.num_envs * base.agents * base.rollout * IMITATION_ROUNDS,
                               model=follower_model(spec.core))  # fmt: skip
            return replace(base, seed=spec.seed, threads=threads, total_steps=total_steps or base.total_steps,
                           model=replace(base.model, core=spec.core), stop_when_solved=0)  # fmt: skip
        if spec.regime == "follower":
            base = preset("follower-lite")
            model = base.model if spec.core == "empty" else follower_model(spec.core)
            steps = total_steps or base.total_steps
        elif spec.regime in FINE_TUNES:  # the imitation run's network; run_one sets init_from
            base = replace(preset("follower-lite"), critic_warmup=CRITIC_WARMUP_UPDATES)
            model, steps = follower_model(spec.core), total_steps or FINE_TUNE_STEPS
        else:
            base = preset("lifelong-mazes-small")
            model, steps = replace(base.model, core=spec.core), total_steps or TOTAL_STEPS
        cfg = replace(base, seed=spec.seed, threads=threads, total_steps=steps, model=model)
        every = max(1, round(LIFELONG_EVAL_EVERY_AGENT_STEPS / (cfg.num_envs * cfg.agents * cfg.rollout)))
        return replace(cfg, eval_every=every, stop_when_solved=0)  # no CSR: nothing is ever "solved"
    regime, *settings = spec.regime.split("+")  # a base regime and the settings changed on it
    if baseline and regime in SF_REGIMES:
        raise ValueError(f"cores: {spec.core} is not PPO; the {spec.regime} regime changes PPO's iteration")
    if baseline:  # one configuration of the baseline; the regime decides the task and the instances
        base = preset(baseline[0].format(spec.reward))
        base = replace(base, task="crowd", eval_seeds=2) if spec.regime == "crowd" else base
    elif spec.regime == "crowd":
        base = preset(f"crowd-{spec.reward}")
    else:
        base = preset(f"bottleneck-{spec.reward}" + ("-paper" if regime in PAPER_REGIMES else ""))
    model = base.model if baseline else replace(base.model, core=spec.core)
    if regime in AUTHORS_NET_REGIMES:
        if spec.core not in AUTHORS_CORES:
            raise ValueError(f"cores: the authors' code has no {spec.core}; the {spec.regime} regime trains "
                             f"{', '.join(AUTHORS_CORES)}")  # fmt: skip
        model = authors_model(spec.core)
    cfg = replace(base, seed=spec.seed, threads=threads, total_steps=total_steps or TOTAL_STEPS, model=model)
    if regime in PAPER_REGIMES:
        cfg = replace(cfg, instances="fixed")
    if regime in SF_REGIMES:
        cfg = replace(cfg, **SF_ITERATION)
    if regime in ("paper", "paper-sf") and spec.core in TRANSFORMER_CORES:
        cfg = replace(cfg, model=replace(model, attn_mask="causal", memory_grad="detach", reset_memory=False))
    for setting in settings:
        cfg = with_setting(cfg, ONE_SETTING[setting])
    per_env = 5 if spec.regime == "crowd" else 2  # agents per environment (crowds: 2, 4, 6, 8 in turn)
    every = max(1, round(EVAL_EVERY_AGENT_STEPS / (cfg.num_envs * per_env * cfg.rollout)))
    return replace(cfg, eval_every=every, stop_when_solved=STOP_WHEN_SOLVED)


def with_setting(cfg: TrainConfig, changes: dict) -> TrainConfig:
    """``cfg`` with a ONE_SETTING entry's fields changed (``model.NAME``: the model's field NAME)."""
    model = {k.removeprefix("model."): v for k, v in changes.items() if k.startswith("model.")}
    top = {k: v for k, v in changes.items() if not k.startswith("model.")}
    return replace(cfg, **top, model=replace(cfg.model, **model))


def grid(cores, rewards, seeds, regimes) -> list[RunSpec]:
    """Ordered so that every stretch of runs completes a comparison: reward by reward, and within a
    reward all cores of one seed and regime before the next seed."""
    return [RunSpec(g, r, c, s) for r in rewards for s in seeds for g in regimes for c in cores]


# -------------------------------------------------------------------------------------------------
# One run (in its own process)


def run_one(spec: RunSpec, work: Path, out: Path, total_steps: int | None, threads: int) -> dict:
    """Trains (or resumes) one run, evaluates its best.pt on the test suite, writes its records and
    summary. Called in a child process by ``run_sweep``."""
    from .checkpoint import list_checkpoints, load_checkpoint, save_policy
    from .eval.play import run_suite
    from .eval.results import write_results
    from .eval.suites import suite_cases
    from .training import make_run, policy_from_checkpoint

    folder = work / spec.name
    cfg = regime_config(spec, total_steps, threads)
    start_from = prerequisite(spec)
    if start_from is not None:  # a fine-tuning run: the policy its imitation run was evaluated with
        source = out / "best" / f"{start_from.name}.pt"
        if not source.exists():
            raise ValueError(f"{spec.name}: starts from {start_from.name}'s policy, and {source} does not exist "
                             f"(sweep --regimes {start_from.regime} first)")  # fmt: skip
        cfg = replace(cfg, init_from=str(source))
    parked = out / "inflight" / spec.name
    if not list_checkpoints(folder / "checkpoints") and list_checkpoints(parked / "checkpoints"):
        unpark(parked, folder)
        print(f"srmt sweep: {spec.name}: resuming from its parked checkpoint in {parked}", file=sys.stderr)
    resume = bool(list_checkpoints(folder / "checkpoints"))
    trainer = make_run(cfg, folder, resume=resume, progress=False, force=not resume)
    with WallClock(folder / "sweep_wall_s.json", resume) as clock:
        last = trainer.run()
    train_s = clock.total()
    suite, lengths = TEST_SUITES.get(spec.regime, ("bottleneck-test", None))
    # the best training-map policy; a task without training-map evaluations (smoke) has the last one
    best = folder / "best.pt" if (folder / "best.pt").exists() else list_checkpoints(folder / "checkpoints")[-1]
    data = load_checkpoint(best)
    policy, trained = policy_from_checkpoint(data)  # its config names what trained it (init_algo: imitation+ppo)
    start = time.perf_counter()
    records, results = run_suite(suite_cases(suite, lengths), suite=suite, policy=policy, cfg=trained,
                                 algorithm=spec.algorithm, checkpoint=f"{spec.name}/{best.name}",
                                 regime=spec.regime)  # fmt: skip
    eval_s = time.perf_counter() - start
    write_results(records, out / "records" / f"{spec.name}.json.gz", indent=None, csv_too=False)
    curve = learning_curve(folder)
    summary = {
        **spec.__dict__,
        "name": spec.name,
        "algorithm": spec.algorithm,
        "agent_steps": trainer.agent_steps,
        "stopped_early": bool(last.get("stopped_early")),
        "train_wall_s": round(train_s, 1),
        "eval_wall_s": round(eval_s, 1),
        "best_train_map_score": list(trainer.best),
        "first_train_map_csr_0.9_at": first_solved_at(curve),
        "train_map_curve": curve,
        "best_checkpoint_update": int(data["update"]),
        **({"starts_from": start_from.name} if start_from is not None else {}),  # the run it fine-tunes
        **{f"test_{k}": round(sum(m[k] for m in results) / len(results), 4) for k in _test_metrics(results)},
    }
    save_policy(data, out / "best" / f"{spec.name}.pt")  # the evaluated policy, without what only resuming needs
    _write_json(out / "summary" / f"{spec.name}.json", summary)  # last: the marker that the run is finished
    shutil.rmtree(parked, ignore_errors=True)  # finished: nothing left to resume
    return summary


def check_prerequisites(specs: list[RunSpec], out: Path, ordered: bool) -> None:
    """A one-line error for a fine-tuning run whose starting run has not finished in ``out`` and is not in
    ``specs`` either (``ordered``: the scheduler runs a grid's starting runs first; otherwise they must have
    finished before)."""
    planned = set(specs) if ordered else set()
    orphans = {s: p for s in specs if (p := prerequisite(s)) and p not in planned and finished(out, p) is None
               and finished(out, s) is None}  # fmt: skip
    if orphans:
        where = f"neither finished in {out} nor in this sweep" if ordered else f"not finished in {out}"
        first = ", ".join(sorted({p.regime for p in orphans.values()}))
        raise ValueError(f"regimes: {', '.join(s.name for s in orphans)} start(s) from a run {where} "
                         f"(sweep {first} first)")  # fmt: skip


def _can_start(spec: RunSpec, out: Path, todo: list[RunSpec], running: dict, work: Path) -> bool:
    """Whether ``spec``'s prerequisite (if any) has finished; one that failed in this sweep (neither to do,
    running here, running in another sweep on ``work`` nor finished) lets the run start, so that it fails
    with the reason."""
    before = prerequisite(spec)
    if before is None or finished(out, before) is not None:
        return True
    return before not in todo and before.name not in running and not held_elsewhere(work, before.name)


def prerequisite(spec: RunSpec) -> RunSpec | None:
    """The run whose evaluated policy ``spec`` starts from (a fine-tuning regime's), or None."""
    base = FINE_TUNES.get(spec.regime)
    return None if base is None else RunSpec(base, spec.reward, spec.core, spec.seed)


class WallClock:
    """A run's training wall time over all its resumptions, kept in ``path`` (``{"train_s": ...}``).
    Rewritten every ``every`` seconds from a background thread, not only when the run ends, so that a
    run killed without warning (the machine taken away) loses at most that much of its time, and the
    parked copy (``park``) carries the time to the machine that resumes it."""

    def __init__(self, path: Path, resume: bool, every: float = 30.0):
        self.path, self.every = path, every
        self.before = json.loads(path.read_text())["train_s"] if resume and path.exists() else 0.0
        self.start = time.perf_counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._keep, daemon=True)

    def total(self) -> float:
        return self.before + time.perf_counter() - self.start

    def _write(self) -> None:
        _write_json(self.path, {"train_s": round(self.total(), 1)})

    def _keep(self) -> None:
        while not self._stop.wait(self.every):
            with contextlib.suppress(OSError):  # the next round retries; the run goes on
                self._write()

    def __enter__(self) -> WallClock:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._write()


def park(folder: Path, parked: Path) -> bool:
    """Copies a running run's newest checkpoint, its best policy (without the optimiser state, which
    only resuming from it would need), config, log and training wall time (``WallClock``) into
    ``parked``, replacing the previous copy as a whole, so a reader never sees half of one. Returns
    False when there is no new checkpoint to park."""
    from .checkpoint import list_checkpoints, load_checkpoint, save_policy, save_travelling

    checkpoints = list_checkpoints(folder / "checkpoints")
    if not checkpoints or (parked / "checkpoints" / checkpoints[-1].name).exists():
        return False
    tmp, old = parked.with_name(parked.name + ".tmp"), parked.with_name(parked.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "checkpoints").mkdir(parents=True)
    newest = load_checkpoint(checkpoints[-1])
    if newest.get("local_keys"):  # what is too large for git stays behind (the resumed run rebuilds it)
        save_travelling(newest, tmp / "checkpoints" / checkpoints[-1].name)
    else:
        shutil.copyfile(checkpoints[-1], tmp / "checkpoints" / checkpoints[-1].name)  # written atomically by the run
    if (folder / "best.pt").exists():  # the best policy so far, for the final evaluation: its weights only
        save_policy(load_checkpoint(folder / "best.pt"), tmp / "best.pt")
    for name in PARKED_FILES:
        if (folder / name).exists():
            shutil.copyfile(folder / name, tmp / name)
    shutil.rmtree(old, ignore_errors=True)
    if parked.exists():
        os.replace(parked, old)
    os.replace(tmp, parked)
    shutil.rmtree(old, ignore_errors=True)
    return True


def unpark(parked: Path, folder: Path) -> None:
    """Seeds an empty run folder from its parked copy (the run then resumes from that checkpoint)."""
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(parked, folder)


def _test_metrics(results: list[dict]) -> tuple[str, ...]:
    """CSR, ISR and SoC; lifelong episodes have throughput instead."""
    return ("CSR", "ISR", "SoC") if results and "CSR" in results[0] else ("avg_throughput",)


EVAL_PREFIX = "charts/eval_"


# Besides the evaluations, the state of the optimisation at each of them: the policy's entropy and
# the learning rate (the KL-adaptive schedule moves it), which tell a run that stalled from one that
# collapsed onto a deterministic policy.
CURVE_TRAINING_KEYS = {"entropy": "losses/entropy", "lr": "charts/lr"}


def learning_curve(folder: Path) -> dict[str, list[float]]:
    """The run's training-map evaluations from its log: ``agent_steps``, one list per evaluated metric
    (CSR and ISR; throughput for lifelong runs), and the entropy and learning rate logged with them,
    in the order they ran."""
    from .runlog import read_log

    rows = [r for r in read_log(folder) if any(k.startswith(EVAL_PREFIX) for k in r)]
    metrics = sorted({k[len(EVAL_PREFIX) :] for r in rows for k in r if k.startswith(EVAL_PREFIX)})
    keys = {m: EVAL_PREFIX + m for m in metrics}
    keys.update({name: key for name, key in CURVE_TRAINING_KEYS.items() if any(key in r for r in rows)})
    curve: dict[str, list[float]] = {"agent_steps": [int(r["agent_steps"]) for r in rows]}
    for name, key in keys.items():
        curve[name] = [float(f"{float(r[key]):.4g}") if key in r else None for r in rows]  # None: not logged
    return curve


def first_solved_at(curve: dict[str, list[float]], threshold: float = 0.9) -> int | None:
    """Agent-steps at the first training-map evaluation with CSR >= threshold."""
    for steps, csr in zip(curve["agent_steps"], curve.get("CSR", [])):
        if csr >= threshold:
            return int(steps)
    return None


def _write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


# -------------------------------------------------------------------------------------------------
# The grid


def finished(out: Path, spec: RunSpec) -> dict | None:
    path = out / "summary" / f"{spec.name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _from_name(name: str) -> RunSpec:
    regime, reward, core, seed = name.rsplit("-", 3)  # regimes may hold hyphens (authors-net-ours)
    return RunSpec(regime, reward, core, int(seed.removeprefix("s")))


def _table_order(spec: RunSpec) -> tuple:
    """The grid order of ``grid`` over the whole of ``out``: reward, seed, regime, core."""
    rewards, cores = ("sparse", "moving_negative", "directional"), ("srmt", "rmt", "attention", "gru", "empty")
    index = lambda seq, x: seq.index(x) if x in seq else len(seq)  # noqa: E731
    return (index(rewards, spec.reward), spec.reward, spec.seed, index(REGIMES, spec.regime), index(cores, spec.core),
            spec.core)  # fmt: skip


def write_progress(out: Path, specs: list[RunSpec], running: set[str] = frozenset(), work: Path | None = None) -> Path:
    """``progress.md``: one row per run of the grid and per run already finished in ``out`` (so a sweep
    over part of the grid does not hide the rest), in grid order. With ``work``, a run that another sweep
    on it trains (``held_elsewhere``) reads "running" too, so two sweeps sharing ``out`` agree."""
    known = {s.name for s in specs}
    summaries = sorted((out / "summary").glob("*.json")) if (out / "summary").exists() else []
    extra = [_from_name(p.stem) for p in summaries if p.stem not in known]
    specs = sorted([*specs, *extra], key=_table_order)
    # A lifelong run has no CSR to reach: its columns are the best training-map throughput and the test's.
    lifelong = bool(specs) and all(spec.regime in LIFELONG_REGIMES for spec in specs)
    header = (
        "| run | status | agent-steps | train wall | best training-map throughput | test throughput (all N) |"
        if lifelong
        else "| run | status | agent-steps | train wall | first eval CSR ≥ 0.9 at | test CSR | test ISR | test SoC |"
    )
    columns = header.count(" | ") + 1
    rows = [header, "|" + "---|" * columns]
    done = 0
    for spec in specs:
        s = finished(out, spec)
        if s is None:
            elsewhere = work is not None and spec.name not in running and held_elsewhere(work, spec.name)
            status = "running" if spec.name in running or elsewhere else "to do"
            parked = _parked_update(out / "inflight" / spec.name)
            if parked is not None:
                status += f" (parked at update {parked:,})"
            rows.append(f"| {spec.name} | {status} |" + " |" * (columns - 2))
            continue
        done += 1
        stop = " (stopped early)" if s["stopped_early"] else ""
        if "test_CSR" in s:
            first = f"{s['first_train_map_csr_0.9_at']:,}" if s["first_train_map_csr_0.9_at"] is not None else "never"
            scores = f"{first} | {s['test_CSR']:.3f} | {s['test_ISR']:.3f} | {s['test_SoC']:.0f}"
        elif lifelong:
            scores = f"{s['best_train_map_score'][0]:.3f} | {s['test_avg_throughput']:.3f}"
        else:  # a lifelong run among CSR runs: its throughput in words, under test CSR
            scores = f"— | {scores_in_words(s)} | |"
        wall = f"{s['train_wall_s'] / 60:.1f} min"
        rows.append(f"| {spec.name} | done{stop} | {s['agent_steps']:,} | {wall} | {scores} |")
    head = f"# Sweep progress\n\n{done} of {len(specs)} runs finished.\n\n"
    path = out / "progress.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + "\n".join(rows) + "\n" + learning_speed_table(out, specs))
    return path


def scores_in_words(summary: dict) -> str:
    """A finished run's test result in words: CSR and ISR, or a lifelong run's throughput."""
    if "test_CSR" in summary:
        return f"test CSR {summary['test_CSR']:.3f} ISR {summary['test_ISR']:.3f}"
    return f"throughput {summary['test_avg_throughput']:.3f}"


def _parked_update(parked: Path) -> int | None:
    """The update of a run's parked checkpoint, None if it has none."""
    from .checkpoint import checkpoint_update, list_checkpoints

    found = list_checkpoints(parked / "checkpoints")
    return checkpoint_update(found[-1]) if found else None


def learning_speed_table(out: Path, specs: list[RunSpec]) -> str:
    """Per regime x reward x core, over the finished seeds: the agent-steps to the first training-map
    evaluation with CSR >= 0.9 (the mean over the seeds that got there, and how many did), and the test
    CSR's mean. How fast each core learns, where the final scores tie."""
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for spec in specs:
        s = finished(out, spec)
        if s is not None and "test_CSR" in s:  # lifelong runs have no CSR to reach
            groups.setdefault((spec.regime, spec.reward, spec.core), []).append(s)
    if not groups:
        return ""
    rows = ["", "## Learning speed", "",
            "| regime | reward | core | seeds | reached training-map CSR ≥ 0.9 | mean agent-steps to it | test CSR |",
            "|---|---|---|---|---|---|---|"]  # fmt: skip
    for (regime, reward, core), runs in groups.items():
        reached = [r["first_train_map_csr_0.9_at"] for r in runs if r["first_train_map_csr_0.9_at"] is not None]
        mean = f"{sum(reached) / len(reached):,.0f}" if reached else "—"
        csr = sum(r["test_CSR"] for r in runs) / len(runs)
        rows.append(f"| {regime} | {reward} | {core} | {len(runs)} | {len(reached)} of {len(runs)} | {mean} "
                    f"| {csr:.3f} |")  # fmt: skip
    return "\n".join(rows) + "\n"


def run_sweep(specs: list[RunSpec], out: Path, work: Path, jobs: int, total_steps: int | None,
              park_every: float = PARK_EVERY_S, threads: int | None = None) -> int:  # fmt: skip
    """Runs every unfinished run of ``specs``, ``jobs`` processes at a time, parking the running ones
    every ``park_every`` seconds (``park``; 0: never, the run folders in ``work`` are enough to resume
    on this machine). ``threads``: intra-op threads per run (None: the cores
    split between the jobs; 0: each run adapts to the load, for a sweep that shares the machine with
    other work). A run that another sweep on the same ``work`` is training (its lock, ``claim``) is
    skipped. Returns the number of failed runs. SIGINT/SIGTERM stop the children (each checkpoints)
    and return."""
    from .threads import threads_per_job

    threads = threads_per_job(jobs) if threads is None else threads
    todo = [s for s in specs if finished(out, s) is None]
    check_prerequisites(specs, out, ordered=True)
    print(f"srmt sweep: {len(specs)} runs, {len(specs) - len(todo)} finished, {len(todo)} to run, "
          f"{jobs} at a time with {threads or 'adaptive'} thread(s) each", file=sys.stderr)  # fmt: skip
    running: dict[str, tuple[subprocess.Popen, RunSpec, float, object]] = {}  # process, run, start, lock
    failed, skipped, walls, start = 0, 0, [], time.perf_counter()
    parked_at = time.perf_counter()
    stopping = {"signum": 0}

    def on_signal(signum, _frame):
        stopping["signum"] = signum
        for proc, *_ in running.values():
            proc.send_signal(signal.SIGTERM)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while (todo or running) and not stopping["signum"]:
            while len(running) < jobs and (ready := [s for s in todo if _can_start(s, out, todo, running, work)]):
                spec = ready[0]
                todo.remove(spec)
                lock = claim(work, spec.name)
                if lock is None:  # two sweeps training one run would write the same folders
                    skipped += 1
                    print(f"skipped  {spec.name}: another sweep is training it ({work / spec.name}.lock)",
                          file=sys.stderr, flush=True)  # fmt: skip
                    continue
                if finished(out, spec) is not None:  # another sweep finished it since this one started
                    lock.close()
                    print(f"skipped  {spec.name}: another sweep finished it", file=sys.stderr, flush=True)
                    continue
                child = {**spec.__dict__, "work": str(work), "out": str(out), "total_steps": total_steps,
                         "threads": threads, "parent": os.getpid()}  # fmt: skip
                cmd = [sys.executable, "-m", "srmt.sweep", json.dumps(child)]
                # Its own session: Ctrl-C (or a kill of the sweep's process group) would otherwise signal
                # each run twice, once directly and once through on_signal, and the second signal ends a
                # run before its stop checkpoint (stop_signals). stop_with_parent covers the sweep's death.
                with open(work / f"{spec.name}.stderr", "a") as log:  # the child keeps its own handle
                    proc = subprocess.Popen(cmd, stdout=log, stderr=log, start_new_session=True)
                running[spec.name] = (proc, spec, time.perf_counter(), lock)
                print(f"started  {spec.name}", file=sys.stderr, flush=True)
                write_progress(out, specs, set(running), work)
            time.sleep(1.0)
            if park_every and time.perf_counter() - parked_at >= park_every:
                parked_at = time.perf_counter()
                for name in running:
                    _park_running(work / name, out / "inflight" / name)
                write_progress(out, specs, set(running), work)  # shows each running run's newest parked update
            for name, (proc, spec, began, lock) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[name]
                lock.close()
                took = time.perf_counter() - began
                s = finished(out, spec)
                if proc.returncode != 0 or s is None:
                    if stopping["signum"]:  # it stopped on the signal before the loop below could park it
                        if park_every:
                            _park_running(work / name, out / "inflight" / name)
                    else:
                        failed += 1
                        print(f"FAILED   {name} (exit {proc.returncode}; see {work / (name + '.stderr')})",
                              file=sys.stderr, flush=True)  # fmt: skip
                    continue
                walls.append(took)
                left = len(todo) + len(running)
                eta = (sum(walls) / len(walls)) * left / jobs
                done = sum(finished(out, x) is not None for x in specs)
                print(f"finished {name}: {scores_in_words(s)}, "
                      f"{s['agent_steps']:,} agent-steps, {took / 60:.1f} min  [{done}/{len(specs)} done, "
                      f"ETA {eta / 60:.0f} min]", file=sys.stderr, flush=True)  # fmt: skip
                write_progress(out, specs, set(running), work)
        for name, (proc, _, _, lock) in running.items():
            proc.wait()  # stopped by a signal: each child wrote a checkpoint, which is parked now
            if park_every:
                _park_running(work / name, out / "inflight" / name)
            lock.close()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        write_progress(out, specs, work=work)
    if skipped:
        print(f"srmt sweep: {skipped} run(s) left to the sweep that is training them; run the same command "
              "again after it to finish the grid", file=sys.stderr)  # fmt: skip
    if stopping["signum"]:
        name, took = signal.Signals(stopping["signum"]).name, (time.perf_counter() - start) / 60
        print(f"srmt sweep: stopped by {name} after {took:.1f} min; run the same command again to continue",
              file=sys.stderr)  # fmt: skip
        return -stopping["signum"]
    return failed


def _park_running(folder: Path, parked: Path) -> None:
    """``park`` for the sweep's loop, never raising (a failed copy is retried at the next round; the
    run itself goes on)."""
    try:
        park(folder, parked)
    except (OSError, ValueError, KeyError) as e:
        print(f"srmt sweep: could not park {folder.name}: {e}", file=sys.stderr, flush=True)


def held_elsewhere(work: Path, name: str) -> bool:
    """Whether another process holds ``name``'s lock (``claim``) in ``work``; creates no lock file."""
    if not (work / f"{name}.lock").exists():
        return False
    handle = claim(work, name)
    if handle is None:
        return True
    handle.close()  # closing the descriptor releases the lock it took
    return False


def claim(work: Path, name: str):
    """An open file holding an exclusive lock on ``work/<name>.lock`` (``work`` created if need be), or
    None while another process (a second sweep on the same ``--work``) holds it. The lock goes with the
    holder, even a killed one."""
    work.mkdir(parents=True, exist_ok=True)
    handle = open(work / f"{name}.lock", "a")  # noqa: SIM115 (held while the run trains, closed by the sweep)
    try:
        import fcntl  # POSIX; elsewhere runs are not locked
    except ImportError:
        return handle
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def ship_best(specs: list[RunSpec], out: Path, work: Path, into: Path) -> list[Path]:
    """For every (regime, reward, core) of the ``ours``, ``crowd``, ``lifelong``, ``follower`` and
    ``imitation-follower-ppo`` regimes whose seeds have all finished, copies the best seed's policy
    (``out/best/<run>.pt``, or the run folder's ``best.pt`` for runs finished before that copy existed) —
    the highest training-map evaluation, CSR then ISR, or throughput for lifelong runs; ties: the lowest
    seed; never the test suite — to ``into/<core>-<reward>.pt`` (ours), ``into/<core>-crowd-<reward>.pt``,
    ``into/<core>-lifelong-mazes.pt``, ``into/<core>-follower-lifelong-mazes.pt`` (Empty's is FollowerLite-ours)
    or ``into/<core>-imitation-lifelong-mazes.pt``. Returns the files
    written."""
    import shutil

    from .checkpoint import load_checkpoint

    names = {
        "ours": "{core}-{reward}.pt",
        "crowd": "{core}-crowd-{reward}.pt",
        "lifelong": "{core}-lifelong-mazes.pt",
        "follower": "{core}-follower-lifelong-mazes.pt",
        "imitation-follower-ppo": "{core}-imitation-lifelong-mazes.pt",
    }
    groups: dict[tuple[str, str, str], list[RunSpec]] = {}
    for spec in specs:
        if spec.regime in names:
            groups.setdefault((spec.regime, spec.reward, spec.core), []).append(spec)
    written = []
    for (regime, reward, core), runs in groups.items():
        kept = [out / "best" / f"{s.name}.pt" for s in runs]
        folders = [k if k.exists() else work / s.name / "best.pt" for s, k in zip(runs, kept)]
        if any(finished(out, s) is None for s in runs) or not all(f.exists() for f in folders):
            continue
        scores = [(tuple(load_checkpoint(f)["best_score"]), -s.seed, f) for s, f in zip(runs, folders)]
        best = max(scores, key=lambda x: (x[0], x[1]))[2]
        into.mkdir(parents=True, exist_ok=True)
        target = into / names[regime].format(core=core, reward=reward)
        shutil.copyfile(best, target)
        written.append(target)
    return written


def finished_speeds(out: Path, specs: list[RunSpec]) -> dict[tuple[str, str], float]:
    """Agent-steps/s of each (regime, core) of ``specs`` that has finished runs in ``out``: their agent-steps
    over their training wall time (training-map evaluations included, the test not), the mean over
    those runs. A resumed sweep's estimate reads these instead of measuring again (minutes for imitation)."""
    seen: dict[tuple[str, str], list[float]] = {}
    for spec in specs:
        summary = finished(out, spec)
        if summary and summary.get("train_wall_s", 0) > 0 and summary.get("agent_steps", 0) > 0:
            seen.setdefault((spec.regime, spec.core), []).append(summary["agent_steps"] / summary["train_wall_s"])
    return {key: sum(v) / len(v) for key, v in seen.items()}


def estimate(
    specs: list[RunSpec],
    jobs: int,
    total_steps: int | None,
    seconds: float = 1.5,
    known: dict[tuple[str, str], float] | None = None,
) -> dict[str, float]:
    """Agent-steps/s of each distinct (regime config, core), measured like ``srmt bench train`` at the
    per-job thread count unless ``known`` (``finished_speeds``) has it, and the grid's time if no run stops
    early (an upper bound)."""
    import tempfile

    from .threads import threads_per_job
    from .training import make_run

    threads = threads_per_job(jobs)
    speeds: dict[tuple[str, str], float] = dict(known or {})
    for spec in specs:
        key = (spec.regime, spec.core)
        if key in speeds:
            continue
        cfg = replace(regime_config(spec, total_steps, threads), eval_every=0, stop_when_solved=0)
        with tempfile.TemporaryDirectory() as tmp:
            from .bench import calls_per_second

            trainer = make_run(cfg, tmp, progress=False)
            # an imitation round (131k agent-steps, a minute or two) is measured once, its start-up included
            warmup = 0 if cfg.algo == "imitation" else 1
            speeds[key] = trainer.steps_per_update * calls_per_second(trainer.update_once, seconds, warmup=warmup)
    seconds_total = sum(regime_config(s, total_steps).total_steps / speeds[(s.regime, s.core)] for s in specs)
    return {"speeds": {f"{r}/{c}": round(v) for (r, c), v in speeds.items()}, "hours": seconds_total / jobs / 3600}


def main(argv: list[str]) -> int:
    """Child-process entry: ``python -m srmt.sweep '<json spec>'``."""
    from .runfolder import Interrupted, stop_with_parent

    args = json.loads(argv[0])
    if "parent" in args:
        stop_with_parent(int(args["parent"]))
    spec = RunSpec(args["regime"], args["reward"], args["core"], int(args["seed"]))
    try:
        summary = run_one(spec, Path(args["work"]), Path(args["out"]), args["total_steps"], int(args["threads"]))
    except Interrupted as stop:
        print(f"srmt sweep: {spec.name}: {stop}", file=sys.stderr)
        return 128 + stop.signum
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
