"""A TorchRL ``EnvBase`` over srmt's batched engine: ``batch_size=[B]`` environments, one multi-agent group
``"agents"`` of N agents with ``(B, N, ...)`` entries, as TorchRL's own multi-agent environments have them:

    ("agents", "observation")  (B, N, C, S, S) float32      ("agents", "action")  (B, N) categorical, 5
    ("agents", "reward")       (B, N, 1) float32            ("agents", "active")  (B, N, 1) bool
    ("agents", "terminated")   (B, N, 1) bool               "done", "terminated", "truncated"  (B, 1) bool

An environment is done when its episode ended (every agent terminated, or the time limit: then
``truncated``); TorchRL resets it on request (``_reset`` masks), drawing its next instance as the engine
would have. Any engine: ``SrmtTorchRLEnv(make_train_env(cfg))`` trains on a task's training maps.
Needs ``pip install torchrl`` (0.15 measured).
"""

from __future__ import annotations

import torch

try:
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as err:  # pragma: no cover - the message is the point
    raise ImportError("srmt.integrations.torchrl needs TorchRL: pip install torchrl") from err

from ..envs.grid import GridEnv


class SrmtTorchRLEnv(EnvBase):
    def __init__(self, engine: GridEnv):
        super().__init__(device=engine.device, batch_size=torch.Size([engine.B]))
        engine.auto_reset = False  # TorchRL resets done environments itself, through _reset
        self.engine = engine
        B, N = engine.B, engine.N
        obs, _ = engine.reset()  # for the observation's shape; TorchRL's first reset starts again
        low = 0.0 if engine.observation == "pogema" else -1.0
        flag = Categorical(2, shape=(B, N, 1), dtype=torch.bool, device=self.device)
        self.observation_spec = Composite(
            agents=Composite(
                observation=Bounded(low, 1.0, shape=obs.shape, dtype=torch.float32, device=self.device),
                active=flag.clone(),
                shape=(B, N),
            ),
            shape=(B,),
        )
        self.action_spec = Composite(
            agents=Composite(action=Categorical(5, shape=(B, N), device=self.device), shape=(B, N)), shape=(B,)
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(B, N, 1), device=self.device), shape=(B, N)), shape=(B,)
        )
        root = Categorical(2, shape=(B, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=root.clone(), terminated=root.clone(), truncated=root.clone(),
                                   agents=Composite(terminated=flag.clone(), shape=(B, N)), shape=(B,))  # fmt: skip
        self._started = False

    def _observation(self, obs: torch.Tensor, done=None, terminated=None, truncated=None, agents_done=None):
        B, N = self.engine.B, self.engine.N
        zeros = torch.zeros(B, 1, dtype=torch.bool, device=self.device)
        agents = {"observation": obs, "active": self.engine.active[..., None].clone()}
        agents["terminated"] = agents_done if agents_done is not None else torch.zeros(B, N, 1, dtype=torch.bool)
        out = {"agents": TensorDict(agents, batch_size=(B, N), device=self.device),
               "done": zeros if done is None else done, "terminated": zeros if terminated is None else terminated,
               "truncated": zeros if truncated is None else truncated}  # fmt: skip
        return TensorDict(out, batch_size=(B,), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or not self._started:
            obs, _ = self.engine.reset(seed=self._seed)
            self._started = True
        else:
            obs = self.engine.reset_envs(mask.reshape(-1))
        return self._observation(obs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get(("agents", "action"))
        if actions.dim() == 3:  # one-hot actions
            actions = actions.argmax(-1)
        obs, reward, terminated, truncated, info = self.engine.step(actions.long())
        done = info["done"][:, None]
        ended = (terminated | ~self.engine.exists).all(1, keepdim=True)  # every agent finished
        out = self._observation(obs, done, ended & done, done & ~ended, terminated[..., None])
        out.set(("agents", "reward"), reward[..., None].float())
        return out

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed
        self._started = False

    _seed: int | None = None
