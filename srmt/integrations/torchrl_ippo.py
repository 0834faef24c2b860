"""IPPO on the Bottleneck with TorchRL's own collector and PPO loss over srmt's engine
(``srmt.integrations.torchrl``): the network is srmt's memory-less policy (Empty core), shared by the agents.

    python examples/torchrl_ippo.py --frames 2e6     # trains, then prints the training-map CSR
    srmt bench torchrl                                # its agent-steps per second beside srmt's own trainer

Needs ``pip install torchrl``. A demonstration that the environment works with TorchRL's stack, not a tuned
recipe: srmt's own trainer (``srmt train``) is the one the results use.
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from ..models.config import ModelConfig
from ..models.policy import ActorCritic
from ..tasks.bottleneck import bottleneck_train_env
from .torchrl import SrmtTorchRLEnv

OBS, ACTION, LOGITS = ("agents", "observation"), ("agents", "action"), ("agents", "logits")


class Head(nn.Module):
    """(B, N, C, S, S) -> srmt's encoder -> one of its heads."""

    def __init__(self, net: ActorCritic, head: nn.Module):
        super().__init__()
        self.net, self.head = net, head

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.net.encoder(obs))


def make_ippo(env: SrmtTorchRLEnv, net: ActorCritic | None = None, lr: float = 1e-3):
    net = net or ActorCritic(ModelConfig(core="empty"))
    actor = ProbabilisticActor(
        TensorDictModule(Head(net, net.actor), in_keys=[OBS], out_keys=[LOGITS]),
        in_keys={"logits": LOGITS}, out_keys=[ACTION], distribution_class=Categorical, return_log_prob=True,
        log_prob_key=("agents", "sample_log_prob"),
    )  # fmt: skip
    critic = ValueOperator(Head(net, net.critic), in_keys=[OBS], out_keys=[("agents", "state_value")])
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.002, normalize_advantage=False)
    keys = dict(
        reward=("agents", "reward"),
        action=ACTION,
        sample_log_prob=("agents", "sample_log_prob"),
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    loss.set_keys(**keys)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    return net, actor, loss, torch.optim.Adam(loss.parameters(), lr=lr)


def train(frames: int, envs: int = 64, rollout: int = 8, seed: int = 1, log=print,
          net: ActorCritic | None = None) -> tuple[ActorCritic, float]:  # fmt: skip
    """IPPO for ``frames`` agent-steps (of ``net``, or a new Empty-core network); returns the network and
    the agent-steps per second."""
    torch.manual_seed(seed)
    env = SrmtTorchRLEnv(bottleneck_train_env(envs, reward="directional", seed=seed))
    env.set_seed(seed)
    net, actor, loss, optim = make_ippo(env, net)
    per_batch = envs * rollout
    batches = max(1, frames // (per_batch * env.engine.N))  # a frame is one environment step, of N agents
    collector = Collector(env, actor, frames_per_batch=per_batch, total_frames=batches * per_batch,
                          auto_register_policy_transforms=False)  # fmt: skip
    start, steps = time.perf_counter(), 0
    for i, batch in enumerate(collector):
        for key in ("done", "terminated"):  # the episode's end, for every agent of it
            nxt = batch.get(("next", key))
            batch.set(("next", "agents", key), nxt.unsqueeze(-1).expand(*nxt.shape[:-1], env.engine.N, 1))
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)  # fmt: skip
        terms = loss(batch)
        total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
        optim.zero_grad()
        total.backward()
        nn.utils.clip_grad_norm_(loss.parameters(), 4.0)
        optim.step()
        collector.update_policy_weights_()
        steps += batch.numel() * env.engine.N
        if i % 50 == 0:
            log(f"{steps:>10,} agent-steps  reward/step {batch['next', 'agents', 'reward'].mean():.4f}")
    return net, steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=float, default=2e6, help="agent-steps to train for")
    args = ap.parse_args(argv)
    net, rate = train(int(args.frames))
    from ..eval.runner import evaluate
    from ..tasks import train_map_cases

    results = evaluate(train_map_cases("bottleneck", 4, 512), net)
    print(f"{rate:,.0f} agent-steps/s; training-map CSR {sum(r['CSR'] for r in results) / len(results):.3f}")
