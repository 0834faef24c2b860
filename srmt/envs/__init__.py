"""Batched POGEMA-exact grid environments."""

from .grid import MOVES, ON_TARGET, GridEnv
from .layout import Layout, lifelong_goal_sequences, make_layout, parse_ascii, random_obstacles, random_starts_goals

__all__ = [
    "MOVES",
    "ON_TARGET",
    "GridEnv",
    "Layout",
    "lifelong_goal_sequences",
    "make_layout",
    "parse_ascii",
    "random_obstacles",
    "random_starts_goals",
]
