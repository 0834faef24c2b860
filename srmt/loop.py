"""The run loop every learner shares: the run folder, resume, signals, periodic evaluation on the
training maps (keeping ``best.pt``), early stopping, logging and checkpoints.

A learner (PPO, QPLEX, MAMBA, imitation) is what changes between algorithms. It holds its networks
and optimisers, collects experience and updates on it; the loop calls it once per update and knows
nothing of how it learns:

    learner = Learner(cfg, env, device, ctx)     # networks, optimisers (before a checkpoint is restored)
    learner.load_state_dict(data)                 # on resume: what its ``state_dict`` saved
    learner.start(env_seed, update)               # the collector, from the restored state
    losses = learner.update(update, total)        # collect and learn; values for the log
    learner.policy, learner.lr, learner.stats     # what acts (evaluated, saved), the logged rate, episodes

``srmt.training`` names the learner of each ``TrainConfig.algo``.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from dataclasses import fields, replace
from pathlib import Path
from typing import ClassVar

import torch
from torch import nn

from . import distributed
from .checkpoint import list_checkpoints, load_checkpoint, load_newest_good, save_checkpoint
from .config import TrainConfig
from .episodes import EpisodeStats
from .eval.runner import evaluate
from .progress import duration
from .runfolder import Interrupted, prepare_run_folder, stop_signals
from .runlog import RunLog
from .tasks import check_observation, get_task, make_train_env, train_map_cases
from .threads import set_threads, threads_per_job
from .training import algo_label


class TrainingError(RuntimeError):
    pass


class NonFinite(Exception):
    """Raised by a learner when ``what`` (a loss, a parameter) stops being finite; the loop turns it
    into a ``TrainingError`` that names the update and the last good checkpoint."""

    def __init__(self, what: str):
        super().__init__(what)
        self.what = what


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """cpu, cuda or auto; plain ``cuda`` is GPU ``local_rank`` (each process of a machine its own)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name not in ("cpu", "cuda") and not name.startswith("cuda:"):
        raise ValueError(f"device: unknown value {name!r}; valid: cpu, cuda, auto")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError("device: cuda was asked for but torch sees no CUDA device")
    return torch.device(f"cuda:{local_rank}" if name == "cuda" and local_rank else name)


def fused_adam(params, **options) -> torch.optim.Adam:
    """Adam in one fused kernel where this torch has one for the device (CPU since torch 2.4), else the
    per-tensor loop: the same update. On a Bottleneck policy (42 small tensors) a CPU step took
    0.47 ms fused against 2.2 ms (measured, 1 thread)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, fused=True, **options)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, **options)


class Learner:
    """The algorithm-specific half of a training run. Subclasses set ``policy`` (the acting network,
    saved as the checkpoint's ``model``), ``optimizer``, ``lr`` and ``sampler`` in ``__init__``, and
    implement ``start`` and ``update``; ``state_dict``/``load_state_dict`` cover those four and are
    extended with whatever else resuming needs."""

    LOSS_KEYS: ClassVar[tuple[str, ...]] = ()  # the losses that get a column in log.csv
    DISTRIBUTED: ClassVar[bool] = False  # whether it trains over several torchrun processes
    # state_dict entries too large to travel (imitation's aggregate of labelled rounds): a sweep's park,
    # which goes into git, leaves them out, and a run resumed from it rebuilds them
    LOCAL_KEYS: ClassVar[tuple[str, ...]] = ()

    policy: nn.Module
    optimizer: torch.optim.Optimizer
    lr: float
    sampler: torch.Generator

    def __init__(self, cfg: TrainConfig, env, device: torch.device, ctx: distributed.Context):
        if ctx.world > 1 and not self.DISTRIBUTED:
            raise ValueError(f"algo: {cfg.algo} trains in one process; torchrun is for PPO")
        self.cfg, self.env, self.device, self.ctx = cfg, env, device, ctx

    def start(self, env_seed: int, update: int) -> None:
        """Starts collecting: fresh episodes from ``env_seed`` (the environments reset: the loop then
        counts their agents), ``update`` updates already done."""
        raise NotImplementedError

    def update(self, update: int, total_updates: int) -> dict[str, float]:
        """One update (the ``update``-th, counting from 0, of ``total_updates``): collect, learn; returns
        what to log. Raises ``NonFinite`` when a loss or a parameter is no longer finite."""
        raise NotImplementedError

    @property
    def stats(self) -> EpisodeStats:
        """The finished training episodes since the last log line."""
        return self.worker.stats

    def state_dict(self) -> dict:
        return {"model": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(), "lr": self.lr,
                "rng_sampler": self.sampler.get_state()}  # fmt: skip

    def load_state_dict(self, data: dict) -> None:
        self.policy.load_state_dict(data["model"])
        self.optimizer.load_state_dict(data["optimizer"])
        self.lr = float(data["lr"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr
        self.sampler.set_state(data["rng_sampler"])


class TrainingRun:
    """One training run of ``learner_class`` in the folder ``out``: ``run()`` trains to the budget."""

    def __init__(
        self,
        cfg: TrainConfig,
        learner_class: type[Learner],
        out: str | Path,
        resume: bool = False,
        progress: bool = True,
        force: bool = False,
    ):
        cfg.validate()
        self.ctx = ctx = distributed.from_environment()
        if cfg.num_envs % ctx.world:
            raise ValueError(f"num_envs: {cfg.num_envs} environments do not split evenly over {ctx.world} processes")
        self.out = Path(out)
        self.ckpt_dir = self.out / "checkpoints"
        self.progress = progress and ctx.main
        self.device = resolve_device(cfg.device, ctx.local_rank)
        distributed.init(ctx, self.device)
        # Rank 0 checks, clears or reads the run folder; the others read its checkpoint after it.
        data = prepare_run_folder(self.out, resume=resume, force=force) if ctx.main else None
        distributed.barrier(ctx)
        if resume and not ctx.main:
            data = load_newest_good(self.ckpt_dir)
        if data is not None:
            saved = TrainConfig.from_dict(json.loads(data["config"]))
            for name in ("task", "model"):
                if getattr(saved, name) != getattr(cfg, name):
                    raise ValueError(f"resume: the run in {self.out} was made with {name}={getattr(saved, name)}, "
                                     f"not {getattr(cfg, name)}")  # fmt: skip
        self.cfg = cfg
        check_observation(cfg.task, cfg.model)
        # Processes of one machine share its cores: a fixed split, unless the user chose a count.
        set_threads(cfg.threads or (threads_per_job(ctx.local_world) if ctx.active else 0))
        torch.manual_seed(cfg.seed)
        self.env = make_train_env(cfg, self.device, ctx.rank, ctx.world)
        self.all_sum = functools.partial(distributed.all_sum, ctx=ctx)
        self.learner = learner_class(cfg, self.env, self.device, ctx)
        if cfg.init_from and data is None:
            self.cfg = cfg = self._init_from(cfg)
        self.best: tuple[float, float] = (-1.0, -1.0)
        self.solved_streak = 0  # training-map evaluations in a row with CSR 1.0 (for stop_when_solved)
        self._told_duration = False
        self.update = 0
        self.agent_steps = 0
        if data is not None:
            self._restore(data)
        # A resumed run starts fresh episodes, from a seed of its own so they differ from the first.
        self.learner.start(cfg.seed if self.update == 0 else cfg.seed * 1_000_003 + self.update, self.update)
        agents = self.all_sum(self.env.exists.sum().float())
        self.steps_per_update = cfg.rollout * int(agents)  # over all processes
        self.total_updates = max(1, math.ceil(cfg.total_steps / self.steps_per_update))
        self.log = RunLog(self.out, loss_keys=learner_class.LOSS_KEYS)
        if ctx.main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.json").write_text(cfg.to_json())
            if data is not None:
                self.log.truncate(self.update)  # drop what was logged after the checkpoint

    def _init_from(self, cfg: TrainConfig) -> TrainConfig:
        """Loads ``init_from``'s policy weights into the learner's policy; returns ``cfg`` with the
        starting weights' algorithm recorded (``init_algo``)."""
        source = load_checkpoint(cfg.init_from, self.device)
        trained = TrainConfig.from_dict(json.loads(source["config"]))
        if trained.model != cfg.model:
            diff = [f.name for f in fields(cfg.model) if getattr(trained.model, f.name) != getattr(cfg.model, f.name)]
            raise ValueError(f"init_from: {source['path']} holds another model ({', '.join(diff)} differ)")
        try:
            self.learner.policy.load_state_dict(source["model"])
        except RuntimeError:
            raise ValueError(f"init_from: the {trained.algo} policy of {source['path']} does not fit a {cfg.algo} "
                             "learner's network") from None  # fmt: skip
        return replace(cfg, init_algo=algo_label(trained))

    @property
    def policy(self) -> nn.Module:
        return self.learner.policy

    def run(self) -> dict[str, float]:
        """Trains to ``total_steps`` (or the early-stopping rule). SIGINT and SIGTERM end the current
        update, write a checkpoint and raise ``Interrupted``."""
        cfg = self.cfg
        last_log: dict[str, float] = {}
        start, steps_at_start = time.perf_counter(), self.agent_steps
        if cfg.stop_when_solved and self.solved_streak >= cfg.stop_when_solved:
            return {"agent_steps": self.agent_steps, "stopped_early": True}  # a resumed run that had stopped
        with stop_signals() as stop:
            while self.update < self.total_updates:
                losses = self.update_once()
                last = self.update == self.total_updates
                evaluated = bool(cfg.eval_every) and (self.update % cfg.eval_every == 0 or last)
                if evaluated and self.ctx.main:
                    losses.update(self._evaluate())
                # Every process stops at the same update: the flags are combined over all of them.
                solved_now = bool(cfg.stop_when_solved) and self.solved_streak >= cfg.stop_when_solved
                flags = distributed.all_max(torch.tensor([stop.signum, int(solved_now)], device=self.device), self.ctx)
                signum, solved = int(flags[0]), bool(flags[1])
                if self.update % cfg.log_every == 0 or last or evaluated or solved or signum:
                    sps = (self.agent_steps - steps_at_start) / (time.perf_counter() - start)
                    last_log = self._log(losses, sps)
                path = None
                if self.update % cfg.checkpoint_every == 0 or last or solved or signum:
                    path = self.save()
                if signum:
                    self.close()
                    launcher = f"torchrun --nproc-per-node {self.ctx.local_world}" if self.ctx.active else ""
                    raise Interrupted(signum, path, self.out, launcher)
                if solved:
                    last_log["stopped_early"] = True
                    if self.progress:
                        print(f"\nsrmt train: training-map CSR 1.0 in {self.solved_streak} evaluations in a row; "
                              f"stopped at {self.agent_steps:,} agent-steps", file=sys.stderr)  # fmt: skip
                    break
        if self.progress:
            print(file=sys.stderr)
        self.close()
        return last_log

    def update_once(self) -> dict[str, float]:
        """The learner's next update, counted."""
        try:
            losses = self.learner.update(self.update, self.total_updates)
        except NonFinite as err:
            found = list_checkpoints(self.ckpt_dir)
            keep = f"the last good checkpoint is {found[-1]}" if found else "no checkpoint was written yet"
            raise TrainingError(f"{err.what} became non-finite at update {self.update + 1}; training stopped, "
                                f"{keep}") from None  # fmt: skip
        self.update += 1
        self.agent_steps += self.steps_per_update
        return losses

    def _evaluate(self) -> dict[str, float]:
        """Sampled episodes on the training maps; keeps the best policy so far as ``best.pt``."""
        cfg = self.cfg
        cases = train_map_cases(cfg.task, cfg.eval_seeds, cfg.episode_steps)
        if not cases:
            return {}
        results = evaluate(cases, self.policy, greedy=False, device=self.device)
        self.policy.train()
        mean = {k: sum(r[k] for r in results) / len(results) for k in results[0]}
        if get_task(cfg.task).lifelong:  # the best policy is the one with the highest throughput
            score, logged = (mean["avg_throughput"], 0.0), {"eval_throughput": mean["avg_throughput"]}
        else:
            score, logged = (mean["CSR"], mean["ISR"]), {"eval_CSR": mean["CSR"], "eval_ISR": mean["ISR"]}
            self.solved_streak = self.solved_streak + 1 if mean["CSR"] == 1.0 else 0
        if score >= self.best:  # on ties the later (longer-trained) policy wins
            self.best = score
            # what acting, shipping and the sweep's final evaluation read: no state too large to travel
            payload = {k: v for k, v in self._payload().items() if k not in (*self.learner.LOCAL_KEYS, "local_keys")}
            save_checkpoint(self.out, 0, payload, keep=0, name="best.pt")
        return logged

    # ---------------------------------------------------------------------------------------------
    # Logging

    def _log(self, losses: dict[str, float], sps: float) -> dict[str, float]:
        stats, lr = self.learner.stats, self.learner.lr
        episodes, n_episodes = stats.global_means(self.all_sum)
        stats.clear()
        record = {"update": self.update, "agent_steps": self.agent_steps, "charts/sps": sps, "charts/lr": lr}
        record.update({f"charts/{k}": v for k, v in episodes.items()})
        record["charts/episodes"] = n_episodes
        record.update({f"charts/{k}": v for k, v in losses.items() if k.startswith("eval_")})
        record.update({f"losses/{k}": v for k, v in losses.items() if k != "total" and not k.startswith("eval_")})
        if self.ctx.main:
            self.log.write(record)
        if self.progress:
            done = self.update / self.total_updates
            bar = "#" * int(24 * done) + "-" * (24 - int(24 * done))
            # Before the first episode ends there is nothing to average: a dash, not nan.
            shown = [k for k in stats.keys if k != "ep_length"]
            ep = "  ".join(f"{k} {episodes[k]:{'+.3f' if k == 'reward' else '.3f'}}" if k in episodes else f"{k} \u2014"
                           for k in shown)  # fmt: skip
            left = (self.total_updates - self.update) * self.steps_per_update / max(sps, 1e-9)
            line = f"[{bar}] {self.agent_steps:>11,} steps {sps:>8,.0f}/s  {ep}  lr {lr:.1e}  {duration(left)} left"
            end = "\r" if sys.stderr.isatty() else "\n"
            if not self._told_duration and self.update < self.total_updates:  # once, at the first log line
                self._told_duration = True
                print(f"srmt train: about {duration(left)} to go at {sps:,.0f} agent-steps/s (each log line updates "
                      "it; evaluations add time, early stopping saves some); Ctrl-C stops with a checkpoint, --resume "
                      "continues", file=sys.stderr)  # fmt: skip
            print(line, end=end, file=sys.stderr, flush=True)
        return record

    def close(self) -> None:
        self.log.close()
        distributed.shutdown(self.ctx)

    # ---------------------------------------------------------------------------------------------
    # Checkpoints: the loop's counters and RNG, and whatever the learner needs to resume

    def save(self) -> Path | None:
        """Rank 0 writes the checkpoint; every process first checks that the weights agree."""
        distributed.check_in_sync(list(self.policy.parameters()), self.ctx)
        if not self.ctx.main:
            return None
        return save_checkpoint(self.ckpt_dir, self.update, self._payload(), self.cfg.keep_checkpoints)

    def _payload(self) -> dict:
        payload = {
            "config": self.cfg.to_json(),
            **self.learner.state_dict(),
            "update": self.update,
            "agent_steps": self.agent_steps,
            "rng_torch": torch.get_rng_state(),
            "best_score": list(self.best),
            "solved_streak": self.solved_streak,
        }
        if self.learner.LOCAL_KEYS:
            payload["local_keys"] = list(self.learner.LOCAL_KEYS)
        return payload

    def _restore(self, data: dict) -> None:
        self.learner.load_state_dict(data)
        self.update, self.agent_steps = int(data["update"]), int(data["agent_steps"])
        torch.set_rng_state(data["rng_torch"])
        self.best = tuple(data.get("best_score", (-1.0, -1.0)))
        self.solved_streak = int(data.get("solved_streak", 0))
