"""Animated SVG of an episode, written directly (no dependencies): the map, agents as filled circles,
their goals as hollow circles of the same colour (as in the paper's Fig. 1B), and a step counter.
Each agent is one ``<circle>`` whose ``cx``/``cy``/``opacity`` are animated with one value per frame."""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

from .record import Episode

COLOURS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45")


def colour(i: int) -> str:
    return COLOURS[i % len(COLOURS)]


def episode_svg(ep: Episode, cell: int = 20, seconds_per_step: float = 0.25, title: str = "") -> str:
    H, W = ep.obstacles.shape
    top = 24  # room for the counter
    width, height = W * cell, H * cell + top
    dur = ep.frames * seconds_per_step
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}">',
        f'<rect x="0" y="0" width="{width}" height="{height}" fill="#ffffff"/>',
    ]
    if title:
        out.append(f"<title>{escape(title)}</title>")
    for r in range(H):
        for c in range(W):
            fill = "#7f8c8d" if ep.obstacles[r, c] else "#f4f6f7"
            out.append(f'<rect x="{c * cell}" y="{top + r * cell}" width="{cell}" height="{cell}" fill="{fill}" '
                       f'stroke="#d0d3d4" stroke-width="0.5"/>')  # fmt: skip
    radius = cell * 0.38

    def animate(attr: str, values: list) -> str:
        joined = ";".join(str(v) for v in values)
        return (f'<animate attributeName="{attr}" values="{joined}" dur="{dur:.3f}s" calcMode="discrete" '
                f'repeatCount="indefinite"/>')  # fmt: skip

    for i in range(ep.goals.shape[1]):
        xs = [int(c) * cell + cell / 2 for c in ep.goals[:, i, 1]]
        ys = [top + int(r) * cell + cell / 2 for r in ep.goals[:, i, 0]]
        circle = f'<circle cx="{xs[0]}" cy="{ys[0]}" r="{radius}" fill="none" stroke="{colour(i)}" stroke-width="2.5"'
        if len(set(zip(xs, ys))) == 1:  # a goal that never moves needs no animation
            out.append(circle + "/>")
        else:  # lifelong: the goal moves on when the agent reaches it
            out += [circle + ">", animate("cx", xs), animate("cy", ys), "</circle>"]
    for i in range(ep.positions.shape[1]):
        xs = [int(c) * cell + cell / 2 for c in ep.positions[:, i, 1]]
        ys = [top + int(r) * cell + cell / 2 for r in ep.positions[:, i, 0]]
        # An agent that reached its goal under on_target=finish disappears, as in POGEMA.
        shown = [1 if a or (k and ep.active[k - 1, i]) else 0 for k, a in enumerate(ep.active[:, i])]
        out.append(f'<circle class="agent" cx="{xs[0]}" cy="{ys[0]}" r="{radius}" fill="{colour(i)}">')
        out += [animate("cx", xs), animate("cy", ys), animate("opacity", shown), "</circle>"]
    for k in range(ep.frames):
        begin, show = k * seconds_per_step, seconds_per_step
        out.append(f'<text class="step" x="4" y="17" font-family="monospace" font-size="14" visibility="hidden">'
                   f'step {k}/{ep.frames - 1}<set attributeName="visibility" to="visible" begin="{begin:.3f}s" '
                   f'dur="{show:.3f}s"/></text>')  # fmt: skip
    out.append("</svg>")
    return "\n".join(out)


def write_svg(ep: Episode, path: str | Path, **kwargs) -> Path:
    path = Path(path)
    path.write_text(episode_svg(ep, **kwargs))
    return path
