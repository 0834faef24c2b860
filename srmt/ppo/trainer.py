"""The PPO trainer: rollout -> GAE -> minibatches of whole environments -> loss -> log, checkpoint.

Read top to bottom, ``Trainer.run`` is the whole algorithm; everything else is bookkeeping.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from pathlib import Path

import torch

from .. import distributed
from ..checkpoint import list_checkpoints, load_newest_good, save_checkpoint
from ..config import TrainConfig
from ..eval.runner import evaluate
from ..models.policy import ActorCritic
from ..progress import duration
from ..runfolder import Interrupted, prepare_run_folder, stop_signals
from ..runlog import RunLog
from ..tasks import check_observation, make_train_env, train_map_cases
from ..threads import adapt_threads, set_threads, threads_per_job
from .gae import gae
from .loss import ppo_loss
from .rollout import Rollout, RolloutWorker


class TrainingError(RuntimeError):
    pass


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


class Trainer:
    # the losses that get a column in log.csv (log.jsonl and TensorBoard keep every logged value)
    LOSS_KEYS: tuple[str, ...] = ("policy", "value", "entropy", "approx_kl", "kl", "clip_frac", "grad_norm")

    def __init__(
        self, cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True, force: bool = False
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
        self.lr = cfg.lr
        self._build_learner()
        self.best: tuple[float, float] = (-1.0, -1.0)
        self.solved_streak = 0  # training-map evaluations in a row with CSR 1.0 (for stop_when_solved)
        self._told_duration = False
        self.update = 0
        self.agent_steps = 0
        self.sampler = torch.Generator(device=self.device).manual_seed(cfg.seed)
        if data is not None:
            self._restore(data)
        # A resumed run starts fresh episodes, from a seed of its own so they differ from the first.
        self.worker = self._make_worker(cfg.seed if self.update == 0 else cfg.seed * 1_000_003 + self.update)
        agents = self.all_sum(self.env.exists.sum().float())
        self.steps_per_update = cfg.rollout * int(agents)  # over all processes
        self.total_updates = max(1, math.ceil(cfg.total_steps / self.steps_per_update))
        self.log = RunLog(self.out, loss_keys=self.LOSS_KEYS)
        if ctx.main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.json").write_text(cfg.to_json())
            if data is not None:
                self.log.truncate(self.update)  # drop what was logged after the checkpoint

    # ---------------------------------------------------------------------------------------------
    # What another algorithm on the same loop replaces (see srmt/qplex/trainer.py)

    def _build_learner(self) -> None:
        """The networks and optimiser (before a checkpoint is restored into them)."""
        self.policy = ActorCritic(self.cfg.model).to(self.device)
        self.optimizer = fused_adam(self.policy.parameters(), lr=self.cfg.lr, eps=1e-5)

    def _make_worker(self, env_seed: int) -> RolloutWorker:
        """What steps the environments (after a checkpoint was restored); it keeps episode statistics in
        ``.stats`` for the log."""
        cfg = self.cfg
        return RolloutWorker(self.env, self.policy, cfg.gamma, env_seed, cfg.seed, self.update * cfg.rollout)

    # ---------------------------------------------------------------------------------------------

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
        """One PPO update: collect a rollout, advantages, the optimiser steps, the learning rate."""
        cfg = self.cfg
        adapt_threads()
        rollout = self.worker.collect(cfg.rollout)
        adv, ret = gae(rollout.reward, rollout.value, rollout.ends, rollout.next_value, cfg.gamma, cfg.gae_lambda)
        losses = self._optimise(rollout, adv, ret)
        losses["kl"] = self._kl_after_update(rollout)
        self.update += 1
        self.agent_steps += self.steps_per_update
        if cfg.lr_schedule == "kl_adaptive":
            self._adapt_lr(losses["kl"])
        elif cfg.lr_schedule == "linear":
            self._set_lr(cfg.lr * (1.0 - self.update / self.total_updates))
        return losses

    def _optimise(self, r: Rollout, adv: torch.Tensor, ret: torch.Tensor) -> dict[str, float]:
        cfg = self.cfg
        B, first = self.env.B, self.env.env_offset
        mask = r.active.float()
        params = list(self.policy.parameters())
        sums: dict[str, float] = {}
        n = 0
        for _ in range(cfg.epochs):
            # Minibatches over the global environment indices (the same on every process); each
            # process takes its own environments of each.
            order = torch.randperm(cfg.num_envs, generator=self.sampler, device=self.device)
            for chunk in order.chunk(cfg.minibatches):
                ids = chunk[(chunk >= first) & (chunk < first + B)] - first
                # Whole environments: every agent and every step, the core unrolled from the stored state.
                logp, ent, value = self.policy.evaluate(r.obs[:, ids], r.actions[:, ids], r.state0[ids],
                                                        r.reset[:, ids], r.active[:, ids])  # fmt: skip
                parts = ppo_loss(
                    logp, ent, value, r.log_prob[:, ids], r.value[:, ids], adv[:, ids], ret[:, ids], mask[:, ids],
                    clip=cfg.clip, value_clip=cfg.value_clip, value_coef=cfg.value_coef,
                    entropy_coef=cfg.entropy_coef, normalize_advantages=cfg.normalize_advantages,
                    all_sum=self.all_sum,
                )  # fmt: skip
                parts = type(parts)(*[self.all_sum(v) if k else v for k, v in enumerate(parts)])  # whole-batch values
                if not torch.isfinite(parts.total):
                    raise TrainingError(self._nonfinite("the loss"))
                self.optimizer.zero_grad(set_to_none=True)
                parts.total.backward()
                distributed.all_sum_grads(params, self.ctx)
                grad_norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                # one op over all parameters: a check per tensor was 2.5% of an update on the Bottleneck
                if not torch.isfinite(torch.cat([p.detach().reshape(-1) for p in params])).all():
                    raise TrainingError(self._nonfinite("a parameter"))
                for key, v in parts._asdict().items():
                    sums[key] = sums.get(key, 0.0) + float(v.detach())
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(grad_norm)
                n += 1
        return {k: v / n for k, v in sums.items()}

    @torch.no_grad()
    def _kl_after_update(self, r: Rollout, max_agents: int = 128) -> float:
        """KL(rollout policy || updated policy) on the first whole environments (by global index) that
        hold up to ``max_agents`` agent slots: 64 environments of the Bottleneck, 2 of a 64-agent
        lifelong batch, so the estimate rests on the same number of agent-steps everywhere and costs
        one extra forward pass of a few environments, not of the whole rollout. Measured after the
        optimiser steps: during a single epoch's first minibatch the two policies are the same."""
        max_envs = max(1, max_agents // self.env.N)
        first = self.env.env_offset
        ids = torch.arange(max(0, min(max_envs - first, self.env.B)), device=self.device)  # global index < max_envs
        logp, _, _ = self.policy.evaluate(r.obs[:, ids], r.actions[:, ids], r.state0[ids], r.reset[:, ids],
                                          r.active[:, ids])  # fmt: skip
        log_ratio = logp - r.log_prob[:, ids]
        mask = r.active[:, ids].float()
        kl = self.all_sum((((log_ratio.exp() - 1) - log_ratio) * mask).sum())
        return float(kl / self.all_sum(mask.sum()).clamp(min=1.0))

    def _adapt_lr(self, kl: float) -> None:
        cfg = self.cfg
        if kl > 2.0 * cfg.target_kl:
            self._set_lr(max(cfg.lr_min, self.lr / 1.5))
        elif kl < 0.5 * cfg.target_kl:
            self._set_lr(min(cfg.lr_max, self.lr * 1.5))

    def _set_lr(self, lr: float) -> None:
        self.lr = lr
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def _evaluate(self) -> dict[str, float]:
        """Sampled episodes on the training maps; keeps the best policy so far as ``best.pt``."""
        cfg = self.cfg
        cases = train_map_cases(cfg.task, cfg.eval_seeds, cfg.episode_steps)
        if not cases:
            return {}
        results = evaluate(cases, self.policy, greedy=False, device=self.device)
        self.policy.train()
        mean = {k: sum(r[k] for r in results) / len(results) for k in results[0]}
        if "avg_throughput" in mean:  # lifelong: the best policy is the one with the highest throughput
            score, logged = (mean["avg_throughput"], 0.0), {"eval_throughput": mean["avg_throughput"]}
        else:
            score, logged = (mean["CSR"], mean["ISR"]), {"eval_CSR": mean["CSR"], "eval_ISR": mean["ISR"]}
            self.solved_streak = self.solved_streak + 1 if mean["CSR"] == 1.0 else 0
        if score >= self.best:  # on ties the later (longer-trained) policy wins
            self.best = score
            save_checkpoint(self.out, 0, self._payload(), keep=0, name="best.pt")
        return logged

    def _nonfinite(self, what: str) -> str:
        found = list_checkpoints(self.ckpt_dir)
        keep = f"the last good checkpoint is {found[-1]}" if found else "no checkpoint was written yet"
        return f"{what} became non-finite at update {self.update + 1}; training stopped, {keep}"

    # ---------------------------------------------------------------------------------------------
    # Logging

    def _log(self, losses: dict[str, float], sps: float) -> dict[str, float]:
        episodes, n_episodes = self.worker.stats.global_means(self.all_sum)
        self.worker.stats.clear()
        record = {"update": self.update, "agent_steps": self.agent_steps, "charts/sps": sps, "charts/lr": self.lr}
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
            shown = [k for k in self.worker.stats.keys if k != "ep_length"]
            ep = "  ".join(f"{k} {episodes[k]:{'+.3f' if k == 'reward' else '.3f'}}" if k in episodes else f"{k} \u2014"
                           for k in shown)  # fmt: skip
            left = (self.total_updates - self.update) * self.steps_per_update / max(sps, 1e-9)
            line = (
                f"[{bar}] {self.agent_steps:>11,} steps {sps:>8,.0f}/s  {ep}  lr {self.lr:.1e}  {duration(left)} left"
            )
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
    # Checkpoints

    def save(self) -> Path | None:
        """Rank 0 writes the checkpoint; every process first checks that the weights agree."""
        distributed.check_in_sync(list(self.policy.parameters()), self.ctx)
        if not self.ctx.main:
            return None
        return save_checkpoint(self.ckpt_dir, self.update, self._payload(), self.cfg.keep_checkpoints)

    def _payload(self) -> dict:
        return {
            "config": self.cfg.to_json(),
            "model": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "update": self.update,
            "agent_steps": self.agent_steps,
            "lr": self.lr,
            "rng_torch": torch.get_rng_state(),
            "rng_sampler": self.sampler.get_state(),
            "best_score": list(self.best),
            "solved_streak": self.solved_streak,
        }

    def _restore(self, data: dict) -> None:
        self.policy.load_state_dict(data["model"])
        self.optimizer.load_state_dict(data["optimizer"])
        self.update, self.agent_steps, self.lr = int(data["update"]), int(data["agent_steps"]), float(data["lr"])
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr
        torch.set_rng_state(data["rng_torch"])
        self.sampler.set_state(data["rng_sampler"])
        self.best = tuple(data.get("best_score", (-1.0, -1.0)))
        self.solved_streak = int(data.get("solved_streak", 0))
