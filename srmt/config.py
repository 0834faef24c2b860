"""Training configuration: frozen dataclasses, named presets, and their command-line form.

Every field of ``TrainConfig`` and of its ``ModelConfig``, ``QplexConfig`` and ``MambaConfig`` is a flag
of ``srmt train`` (``--lr 3e-4``, ``--core rmt``, ``--no-reset-memory``, ``--num-kernel 10``); the text
under each field is its ``--help``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
from dataclasses import dataclass, field, fields, replace
from typing import Any

from .imitation.config import ImitationConfig
from .mamba.config import MambaConfig
from .models.config import MODEL_SIZES, ModelConfig
from .parsing import count
from .qplex.config import QplexConfig
from .tasks import TRAIN_TASKS


@dataclass(frozen=True)
class TrainConfig:
    algo: str = "ppo"
    """ppo (any core) | qplex (value-based, srmt/qplex) | mamba (model-based, srmt/mamba) | imitation (of the
    PIBT planner, any core: behaviour cloning then DAgger, srmt/imitation); the others ignore the PPO-only
    fields below"""
    task: str = "bottleneck"
    """bottleneck (the 16 training maps) | crowd (those corridors with 2, 4, 6 and 8 agents, see
    srmt/tasks/crowd.py) | lifelong-mazes | lifelong-random (the POGEMA benchmark's training maps, restart,
    soft, radius 5) | corridor (one agent, a 5-cell corridor: the smoke test)"""
    agents: int = 64
    """agents per environment of the lifelong tasks"""
    reward: str = "sparse"
    """sparse | directional | directional_negative | moving_negative | dense | follower (lifelong)"""
    instances: str = "fresh"
    """fresh: a new start/goal draw every episode; fixed: one per environment (the reference)"""
    instances_per_map: int = 0
    """with instances fixed, on the Bottleneck: how many distinct instances each map has across all the
    environments (0: each environment its own); the authors' 16 environments each drew one instance of every
    map, 16 per map"""
    episode_steps: int = 512
    """episode limit of the training maps"""
    collisions: str = ""
    """lifelong tasks: the training environments' collision system (soft | priority | block_both; empty: the
    task's, soft); evaluations keep the task's. Follower trained with priority and was tested with soft"""
    seed: int = 1
    device: str = "auto"
    """cpu | cuda | auto"""
    threads: int = 0
    """torch CPU threads (0: adapt to the load, re-read every few seconds: all cores when the machine is idle,
    fewer when other processes keep cores busy; see srmt/threads.py)"""
    num_envs: int = 256
    """environments stepped together (2 agents each on the Bottleneck)"""
    rollout: int = 8
    """steps per environment between updates (T)"""
    total_steps: int = 20_000_000
    """agent-steps to train for"""
    lr: float = 1.3e-4
    lr_schedule: str = "kl_adaptive"
    """kl_adaptive (lr / 1.5 when KL > 2 x target, x 1.5 when below half; KL after the update) |
    kl_adaptive_minibatch (the same rule after every minibatch, on its KL before its step: sample-factory's) |
    constant | linear (to 0)"""
    target_kl: float = 0.008
    lr_min: float = 1e-6
    lr_max: float = 1e-2
    gamma: float = 0.9716
    gae_lambda: float = 0.95
    clip: float = 0.2
    """PPO ratio clip"""
    value_clip: float = 1.0
    value_coef: float = 0.5
    entropy_coef: float = 0.0156
    max_grad_norm: float = 4.0
    epochs: int = 1
    minibatches: int = 1
    """minibatches per epoch, each a set of whole environments (all agents, all T steps)"""
    normalize_advantages: bool = True
    loss: str = "ppo"
    """PPO's loss and step: ppo (0.5 x value_coef x the squared value error, the ratio clipped to
    [1 - clip, 1 + clip], Adam eps 1e-5) | sample-factory (as its APPO learner, which the authors trained
    with: value_coef x the squared value error, the ratio clamped to [0.05, 20] and clipped to
    [1 / (1 + clip), 1 + clip], every step's learning rate scaled by the rollout's fraction of active
    agent-steps, Adam eps 1e-6)"""
    log_every: int = 20
    """updates between log lines and log records"""
    checkpoint_every: int = 200
    """updates between checkpoints"""
    keep_checkpoints: int = 3
    eval_every: int = 100
    """updates between evaluations on the training maps (sampled actions, test seeds 0..eval_seeds-1);
    the best one is kept as best.pt (0: never)"""
    eval_seeds: int = 4
    stop_when_solved: int = 0
    """stop early once the training-map evaluation scored CSR 1.0 this many times in a row (0: never);
    srmt sweep applies one such rule to every run"""
    init_from: str = ""
    """a checkpoint or run folder whose policy weights start this run (fine-tuning, e.g. PPO from an
    imitation policy); its model must be this run's"""
    critic_warmup: int = 0
    """PPO: updates at the run's start in which only the value head learns (the policy, its encoder and
    core stay as they are, the learning rate is not adapted): a policy fine-tuned from --init-from is then
    not pushed around by the advantages of an untrained critic"""
    kickstart: float = 0.0
    """PPO: the weight, at the run's start, of the cross-entropy to the expert's actions (--expert, which sees
    the whole map) in the loss (kickstarting, Schmitt et al. 2018): the expert labels every rollout step, the
    loss adds weight x mean over active agent-steps of -log pi(expert's action), and the weight falls linearly
    to 0 over kickstart_steps agent-steps, so the teacher holds a fine-tuned policy at first and then lets go
    (0: plain PPO)"""
    kickstart_steps: int = 0
    """PPO: agent-steps from the run's start over which the kickstart weight falls to 0"""
    init_algo: str = ""
    """set from init_from's checkpoint: the algorithm(s) that trained the starting weights (records name
    the run's algorithm e.g. imitation+ppo)"""
    model: ModelConfig = field(default_factory=ModelConfig)
    qplex: QplexConfig = field(default_factory=QplexConfig)
    mamba: MambaConfig = field(default_factory=MambaConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)

    def validate(self) -> None:
        """One-line errors for values no run can use."""
        positive = ("num_envs", "rollout", "total_steps", "epochs", "minibatches", "log_every", "checkpoint_every",
                    "keep_checkpoints", "eval_seeds")  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be at least 1, got {getattr(self, name)}")
        for name in ("eval_every", "stop_when_solved", "threads", "critic_warmup", "instances_per_map",
                     "kickstart_steps"):  # fmt: skip
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be 0 or more, got {getattr(self, name)}")
        for name in ("lr", "lr_min", "lr_max", "target_kl", "clip", "value_clip"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be greater than 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: must be between 0 and 1, got {getattr(self, name)}")
        if self.minibatches > self.num_envs:
            raise ValueError(f"minibatches: {self.minibatches} is more than num_envs {self.num_envs}")
        if self.instances_per_map and self.task != "bottleneck":
            raise ValueError(f"instances_per_map: only the Bottleneck has maps with fixed instances, not {self.task}")
        if self.instances_per_map and self.instances != "fixed":
            raise ValueError(
                f"instances_per_map: {self.instances_per_map} needs instances fixed, got {self.instances!r}"
            )
        if self.stop_when_solved and not self.eval_every:
            raise ValueError("stop_when_solved: needs evaluations (eval_every > 0)")
        choices = {
            "algo": ALGOS,
            "task": TRAIN_TASKS,
            "instances": ("fresh", "fixed"),
            "lr_schedule": ("kl_adaptive", "kl_adaptive_minibatch", "constant", "linear"),
            "loss": LOSS_FORMS,
            "reward": (*REWARD_NAMES, "follower"),
        }
        for name, valid in choices.items():
            if getattr(self, name) not in valid:
                raise ValueError(f"{name}: unknown value {getattr(self, name)!r}; valid: {', '.join(valid)}")
        if self.collisions:
            from .envs.collisions import COLLISION_SYSTEMS
            from .tasks import get_task

            if self.collisions not in COLLISION_SYSTEMS:
                valid = ", ".join(COLLISION_SYSTEMS)
                raise ValueError(f"collisions: unknown value {self.collisions!r}; valid: {valid} (or empty)")
            if not get_task(self.task).lifelong:
                raise ValueError(f"collisions: only the lifelong tasks train with another system, not {self.task}")
        if self.algo == "qplex":
            self.qplex.validate()
        if self.algo == "mamba":
            self.mamba.validate()
        if not self.kickstart >= 0:
            raise ValueError(f"kickstart: must be 0 or more, got {self.kickstart}")
        if self.loss != "ppo" and self.algo != "ppo":
            raise ValueError(f"loss: {self.loss} is a form of PPO's loss; algo {self.algo} has its own")
        if self.kickstart and self.algo != "ppo":
            raise ValueError(f"kickstart: adds the expert's cross-entropy to PPO's loss; algo {self.algo} has none")
        if self.kickstart and not self.kickstart_steps:
            raise ValueError("kickstart: needs --kickstart-steps, the agent-steps over which its weight falls to 0")
        if self.algo == "imitation" or self.kickstart:
            self.imitation.validate()
            from .envs.observe import PLANNED

            if self.imitation.expert == "pibt-follower" and self.model.observation not in PLANNED:
                raise ValueError(
                    f"expert: pibt-follower follows Follower's planner, which the "
                    f"{self.model.observation!r} observation does not run; use --observation follower"
                )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        nested = {name: cls(**data.pop(name, {})) for name, cls in NESTED.items()}  # older configs lack some
        known = {f.name for f in fields(TrainConfig)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"config: unknown fields {sorted(unknown)}")
        return TrainConfig(**data, **nested)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _paper(reward: str) -> TrainConfig:
    # The paper's hyper-parameters (its Table 1). Its minibatch of 16384 samples of 8-step rollouts
    # is 1024 environments x 2 agents x 8 steps here.
    return TrainConfig(reward=reward, num_envs=1024)


def _fast(reward: str) -> TrainConfig:
    # What trains the Bottleneck fastest on a CPU, measured on seed 1 (docs/design.md): half the paper's
    # batch in four minibatches (so PPO's clip acts on three of them), lr 1e-3 with the KL-adaptive
    # schedule capped at 3e-3, raw (not normalised) advantages and a small entropy bonus. Normalised
    # advantages turn the many signal-free batches of the sparse reward into unit-size noise that walks
    # the policy away; raw advantages keep those steps small.
    return TrainConfig(
        reward=reward,
        num_envs=512,
        minibatches=4,
        lr=1e-3,
        lr_max=3e-3,
        normalize_advantages=False,
        entropy_coef=0.002,
    )


ALGOS = ("ppo", "qplex", "mamba", "imitation")  # PPO with any core, the two external baselines, imitation
LOSS_FORMS = ("ppo", "sample-factory")  # TrainConfig.loss
# TrainConfig fields that are dataclasses of flags
NESTED = {"model": ModelConfig, "qplex": QplexConfig, "mamba": MambaConfig, "imitation": ImitationConfig}
REWARD_NAMES = ("sparse", "directional", "directional_negative", "moving_negative", "dense")
PRESETS: dict[str, TrainConfig] = {}
for _r in REWARD_NAMES:
    PRESETS[f"bottleneck-{_r}"] = _fast(_r)
    PRESETS[f"bottleneck-{_r}-paper"] = _paper(_r)
for _r in REWARD_NAMES:
    # Crowds: the same recipe on the mixed 2/4/6/8-agent corridors; their periodic evaluation plays
    # 16 lengths x 4 crowd sizes x 2 seeds.
    PRESETS[f"crowd-{_r}"] = replace(_fast(_r), task="crowd", eval_seeds=2)
# Lifelong MAPF on the benchmark's training maps. "-small" is a first CPU-sized setting (not tuned):
# the Bottleneck model widened to 64 at radius 5, 16 environments x 64 agents. "-authors" is the
# authors' lifelong size (64 filters x 8 blocks, core 512, 8 heads, as the paper's appendix gives it),
# for a GPU.
PRESETS["lifelong-mazes-small"] = TrainConfig(
    task="lifelong-mazes", reward="follower", num_envs=16, episode_steps=512, lr=3e-4, lr_max=1e-3, minibatches=4,
    normalize_advantages=False, entropy_coef=0.002, eval_every=50, eval_seeds=1, model=MODEL_SIZES["lifelong"],
)  # fmt: skip
# FollowerLite's training (learn-to-follow's model/follower-lite/config.json) on our lifelong task: Follower's
# observation and reward, its network, its PPO settings (gamma 0.9716, lr 1.3347e-4 adaptive on KL 0.008,
# entropy 0.01566, clip 0.2, value clip 1, grad norm 4, one epoch, normalised advantages) and its batch of
# 16384 agent-steps per gradient step (32 environments x 64 agents x 8 steps), for its 20,447,232 agent-steps.
# Not carried over: its LAMB optimiser (ours is Adam), its 128-256 agents per environment on its own mazes,
# and its priority collisions in training (ours: the benchmark's training mazes, 64 agents, soft).
PRESETS["follower-lite"] = TrainConfig(
    task="lifelong-mazes", reward="follower", num_envs=32, agents=64, episode_steps=512, rollout=8,
    total_steps=20_447_232, lr=1.3347456146776084e-4, target_kl=0.008, gamma=0.9716217557830402,
    entropy_coef=0.01565534270884748, eval_every=100, eval_seeds=1, checkpoint_every=50,
    model=MODEL_SIZES["follower-lite"],
)  # fmt: skip
# The cores on Follower's observation (sweep regime follower): FollowerLite's training, the network the
# lifelong size (16-filter encoder into a 64-wide core) on Follower's observation (radius 3, 2 channels);
# --core picks the core (GRU: the best decentralised policy of docs/RESULTS.md on the mazes).
PRESETS["follower-lifelong"] = replace(
    PRESETS["follower-lite"],
    model=replace(MODEL_SIZES["lifelong"], core="gru", observation="follower", obs_radius=3, obs_channels=2),
)
# Imitation of PIBT on the lifelong mazes (srmt/imitation): the lifelong-mazes-small network; a round is
# 128 steps (the benchmark's maze episodes) of 16 training mazes x 64 agents from a fresh start; two
# rounds of behaviour cloning, then DAgger with the expert's share halving each round; per round
# 2 x 4 batches of 4 environment-rounds from the aggregate of the last 16 rounds; 60 rounds.
PRESETS["imitation-lifelong-mazes"] = replace(
    PRESETS["lifelong-mazes-small"], algo="imitation", rollout=128, episode_steps=128, lr=1e-3, epochs=2,
    total_steps=16 * 64 * 128 * 60, log_every=1, eval_every=5, checkpoint_every=5, keep_checkpoints=1,
)  # fmt: skip
PRESETS["lifelong-mazes-authors"] = replace(
    PRESETS["lifelong-mazes-small"], num_envs=64, total_steps=2_000_000_000, model=MODEL_SIZES["lifelong-authors"]
)


def _qplex(reward: str) -> TrainConfig:
    # QPLEX with PyMARL's settings (srmt/qplex/config.py defaults; RMSprop lr 5e-4, gamma 0.99, clip 10).
    # One update: 32 environments x 64 steps = 4096 agent-steps, so the training-map evaluation every
    # 100 updates is ~410k agent-steps apart, as for PPO in the sweep.
    # One gradient step per 8 collected episodes, not PyMARL's one per episode: a Bottleneck episode is
    # 512 steps (SMAC's are ~50-150), and a step on 32 of them takes about a second on a CPU core, so
    # PyMARL's ratio would make one 2e7 run last ~8 hours. Each stored step is still replayed ~4 times.
    # The target networks are copied every 1600 episodes, so that a copy comes after 200 gradient steps
    # as in PyMARL (one step per episode, a copy every 200 episodes); copying every 200 episodes here
    # left 25 gradient steps per copy (the first seed-1 runs, kept in docs/results/qplex-target200/).
    return TrainConfig(algo="qplex", reward=reward, num_envs=32, rollout=64, lr=5e-4, lr_schedule="constant",
                       gamma=0.99, max_grad_norm=10.0, log_every=10, checkpoint_every=50, eval_every=100,
                       model=ModelConfig(core="gru"),
                       qplex=QplexConfig(episodes_per_update=8, target_update_episodes=1600))  # fmt: skip


for _r in REWARD_NAMES:
    PRESETS[f"qplex-{_r}"] = _qplex(_r)
PRESETS["smoke"] = TrainConfig(
    task="corridor",
    reward="sparse",
    episode_steps=6,
    num_envs=64,
    rollout=8,
    total_steps=64 * 8 * 300,
    lr=3e-3,
    lr_schedule="constant",
    minibatches=1,
    epochs=2,
    entropy_coef=0.01,
    log_every=50,
    checkpoint_every=100,
    eval_every=0,
)

# QPLEX on the one-agent corridor (the tests' learning check): a small buffer and a short epsilon
# schedule, so about 10k agent-steps suffice. (Target copies every 40 episodes instead of 200 made the
# Q-values climb past the largest return and the policy collapse: measured, kept at PyMARL's 200.)
PRESETS["qplex-smoke"] = replace(
    _qplex("sparse"), task="corridor", episode_steps=6, num_envs=16, rollout=6, total_steps=16 * 6 * 100,
    eval_every=0, log_every=20, checkpoint_every=40,
    qplex=QplexConfig(buffer_episodes=400, batch_episodes=16, episodes_per_update=4, epsilon_anneal_steps=4000),
)  # fmt: skip


def _mamba(reward: str, small: bool) -> TrainConfig:
    # MAMBA with the authors' SMAC-optimal settings (srmt/mamba/config.py), 8 environments x 64 steps
    # per update; "-small" is a CPU-sized model and update schedule (see MAMBA_SMALL).
    cfg = TrainConfig(algo="mamba", reward=reward, num_envs=8, rollout=64, gamma=0.99, lr_schedule="constant",
                      log_every=20, checkpoint_every=100, eval_every=400)  # fmt: skip
    return replace(cfg, num_envs=32, eval_every=100, mamba=MAMBA_SMALL) if small else cfg


# A MAMBA that fits a CPU core: widths 64, 8 x 8 categoricals, one attention layer; one training round
# (8 world-model updates, 1 actor-critic update of 2 PPO epochs) per 4 collected episodes.
MAMBA_SMALL = MambaConfig(mamba_hidden=64, deterministic=64, categoricals=8, classes=8, attention_layers=1,
                          attention_heads=4, model_epochs=8, agent_epochs=1, ppo_epochs=2,
                          episodes_per_round=4.0)  # fmt: skip
for _r in REWARD_NAMES:
    PRESETS[f"mamba-{_r}"] = _mamba(_r, small=False)
    PRESETS[f"mamba-small-{_r}"] = _mamba(_r, small=True)
PRESETS["mamba-smoke"] = replace(
    PRESETS["mamba-small-sparse"], task="corridor", episode_steps=6, num_envs=16, rollout=6, total_steps=16 * 6 * 100,
    eval_every=0, log_every=20, checkpoint_every=40,
    mamba=replace(MAMBA_SMALL, min_buffer=200, episodes_per_round=8.0, seq_length=6, batch_seqs=16, model_epochs=4,
                  entropy=0.01, weight_init="pytorch"),
)  # fmt: skip
# (mamba-smoke's entropy bonus is 10x the authors': at 1e-3 the actor collapsed onto "stay" before the
# world model had learned the rare arrival reward, measured on the corridor. Its initialisation is
# PyTorch's: with the authors' the corridor was not learnt in any of 4 runs of 28.8k agent-steps (seeds
# 0 and 1; entropy 0.03; the directional reward; training CSR at most 0.31), against 2 of 2 runs that
# learnt it with PyTorch's; see RESULTS.md.)


def preset(name: str) -> TrainConfig:
    if name not in PRESETS:
        raise ValueError(f"preset: unknown name {name!r}; valid: {', '.join(PRESETS)}")
    return PRESETS[name]


# -------------------------------------------------------------------------------------------------
# Dataclass fields as command-line flags


def field_docs(cls) -> dict[str, str]:
    """The string literal written under each field of a dataclass (its documentation)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def _flag_fields():
    """(dataclass, field) for every flag: the train fields, then the model and QPLEX fields."""
    out = [(TrainConfig, f) for f in fields(TrainConfig) if f.name not in NESTED]
    for cls in NESTED.values():
        out += [(cls, f) for f in fields(cls)]
    return out


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    classes = (TrainConfig, *NESTED.values())
    defaults = {cls: cls() for cls in classes}
    docs = {cls: field_docs(cls) for cls in classes}
    for cls, f in _flag_fields():
        default = getattr(defaults[cls], f.name)
        flag = "--" + f.name.replace("_", "-")
        text = docs[cls].get(f.name, "")
        text = f"{text} (default: from the preset)" if text else "default: from the preset"
        text = text.replace("%", "%%")  # argparse formats help texts with %
        if isinstance(default, bool):
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None, help=text)
        else:
            kind = count if type(default) is int else type(default)  # counts as the docs write them: 2e7
            parser.add_argument(flag, dest=f.name, type=kind, default=None, metavar=type(default).__name__,
                                help=text)  # fmt: skip


def config_from_args(base: TrainConfig, args: argparse.Namespace) -> TrainConfig:
    """``base`` with every flag that was given on the command line."""
    given: dict[type, dict] = {cls: {} for cls in (TrainConfig, *NESTED.values())}
    for cls, f in _flag_fields():
        value = getattr(args, f.name, None)
        if value is not None:
            given[cls][f.name] = value
    model = given[ModelConfig]
    if "observation" in model and model["observation"] != base.model.observation:
        # A new observation brings its window and channels unless they are given too (--observation follower:
        # radius 3, 2 channels), so one flag switches a preset's network to it.
        from .envs.observe import observation_channels
        from .tasks import task_radius

        task = given[TrainConfig].get("task", base.task)
        model.setdefault("obs_channels", observation_channels(model["observation"]))
        model.setdefault("obs_radius", task_radius(task, model["observation"]))
    nested = {name: replace(getattr(base, name), **given[cls]) for name, cls in NESTED.items()}
    return replace(base, **given[TrainConfig], **nested)
