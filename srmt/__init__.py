"""srmt: Shared Recurrent Memory Transformer for multi-agent pathfinding."""

__version__ = "0.1.0"
