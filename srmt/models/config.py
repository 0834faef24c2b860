"""Model configuration: a frozen dataclass, and the model sizes of the presets by name."""

from __future__ import annotations

from dataclasses import dataclass, replace

# the cores by name, here without torch so that a command can refuse an unknown core before importing it
CORE_NAMES = ("srmt", "rmt", "attention", "gru", "empty")
INITS = ("ppo", "sample-factory")  # ModelConfig.init


@dataclass(frozen=True)
class ModelConfig:
    core: str = "srmt"
    """srmt | rmt | attention | gru | empty"""
    observation: str = "srmt"
    """what the network sees: srmt (shortest path, agents, others' goals; 3 channels) | follower (Follower's
    planner path, agents; 2 channels, radius 3) | follower-r5 (the same at the engine's radius) |
    follower-plain (its planner without congestion costs, radius 3); the follower ones on lifelong tasks |
    authors (srmt's channels with the path of that cost-free planner: the authors' code's observation)"""
    obs_channels: int = 3
    obs_radius: int = 2
    """observation window is (2r+1)^2"""
    encoder_filters: int = 8
    encoder_blocks: int = 1
    hidden: int = 16
    """encoder output and transformer width"""
    projection: bool = True
    """a linear layer from the encoder's conv features to hidden (False: the features themselves, hidden =
    filters x window cells; FollowerLite)"""
    relu_skip: bool = False
    """residual blocks add ReLU(x) rather than x (Sample Factory's block, FollowerLite's weights)"""
    heads: int = 4
    mlp_ratio: int = 4
    """the transformer MLP is mlp_ratio * hidden wide"""
    history: int = 8
    """past observation embeddings in each agent's token sequence"""
    dropout: float = 0.0
    gru_hidden: int = 16
    attn_mask: str = "full"
    """full (the paper) | causal (the reference code: the memory token sees only itself)"""
    memory_grad: str = "through"
    """through: gradients flow through memory and history across the rollout window (the paper);
    detach: the recurrent state enters each step as a constant (the reference code)"""
    reset_memory: bool = True
    """reset memory and history at an episode's start (False: the reference code's training)"""
    variant: str = "paper"
    """paper | authors: the memory cores as the authors' code computes them (for their converted weights,
    ``srmt import-authors``): GPT-2's block (tanh GELU, no LayerNorm on the shared memories), no memory
    token at an episode's first step (the first memory is the current token's output), a history of
    zero vectors that attention reads from the start, and a shared pool of every agent's memory, the
    inactive agents' too; with attn_mask causal and no reset_memory, as their code runs"""
    init: str = "ppo"
    """the starting weights: ppo (orthogonal, gain sqrt(2) in hidden layers, 0.01 for the policy head, 1 for the
    value head; learned positions and memory at std 0.02) | sample-factory (as the authors' trainer
    initialises their network: orthogonal with gain 1 for every linear and convolution layer and both heads;
    in the authors variant the GPT-2 block's layers at std 0.02 and the positions at std 1)"""

    @property
    def window(self) -> int:
        """The observation window's side, ``2 * obs_radius + 1``."""
        return 2 * self.obs_radius + 1

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """One agent's observation: (channels, window, window)."""
        return (self.obs_channels, self.window, self.window)


# The model sizes srmt trains: the Bottleneck's (the paper's), the lifelong one of the shipped
# ``*-lifelong-mazes.pt`` policies (preset lifelong-mazes-small, a CPU size), and the authors' lifelong
# size (preset lifelong-mazes-authors: 64 filters x 8 residual blocks, core 512 wide, 8 heads; a GPU's).
MODEL_SIZES = {
    "bottleneck": ModelConfig(),
    "lifelong": ModelConfig(obs_radius=5, encoder_filters=16, hidden=64, heads=4, gru_hidden=64),
    "lifelong-authors": ModelConfig(
        obs_radius=5, encoder_filters=64, encoder_blocks=8, hidden=512, heads=8, gru_hidden=512
    ),  # fmt: skip
    # Follower's published FollowerLite: Follower's 2-channel observation at radius 3, 8 filters, one
    # Sample Factory block, the heads straight off the 8 x 7 x 7 features; 3,678 parameters.
    "follower-lite": ModelConfig(
        core="empty",
        observation="follower",
        obs_channels=2,
        obs_radius=3,
        encoder_filters=8,
        encoder_blocks=1,
        hidden=392,
        projection=False,
        relu_skip=True,
    ),  # fmt: skip
}


# The authors' Bottleneck network (their code's ExperimentBtlnck: 8 filters, one Sample Factory block, a
# projection to 16, a 16-wide GPT-2 core with 4 heads over 8 past steps) in the authors variant, seeing
# their observation: what ``srmt import-authors`` maps their checkpoints onto, and the network of the
# sweep's authors-net regime (our trainer on their network).
MODEL_SIZES["authors"] = ModelConfig(
    observation="authors", relu_skip=True, attn_mask="causal", memory_grad="detach", reset_memory=False,
    variant="authors",
)  # fmt: skip


def authors_model(core: str, **overrides) -> ModelConfig:
    """The authors' network (size ``authors``) with ``core``; Empty has no core, so none of the variant's
    core settings (they stay ModelConfig's defaults)."""
    model = replace(MODEL_SIZES["authors"], core=core, **overrides)
    if core == "empty":
        default = ModelConfig()
        core_only = ("attn_mask", "memory_grad", "reset_memory", "variant")
        model = replace(model, **{f: getattr(default, f) for f in core_only})
    return model


# Sizes that are some cores' only: FollowerLite is one published network (Empty's), the authors' code
# has SRMT, RMT and Empty.
SIZE_CORES = {"follower-lite": ("empty",), "authors": ("srmt", "rmt", "empty")}


def policy_observation(policy) -> str:
    """The observation a network (``ActorCritic``, QPLEX's or MAMBA's agent) was built for."""
    cfg = getattr(policy, "model_cfg", None) or getattr(policy, "cfg", None)
    return getattr(cfg, "observation", "srmt")


def model_size(name: str, **overrides) -> ModelConfig:
    if name not in MODEL_SIZES:
        raise ValueError(f"model size: unknown name {name!r}; valid: {', '.join(MODEL_SIZES)}")
    if name == "authors":
        return authors_model(overrides.pop("core", MODEL_SIZES[name].core), **overrides)
    return replace(MODEL_SIZES[name], **overrides)
