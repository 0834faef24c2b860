"""GIF of an episode, one frame per step, drawn with Pillow."""

from __future__ import annotations

from pathlib import Path

from PIL import Image, ImageDraw

from .record import Episode
from .svg import colour


def episode_frames(ep: Episode, cell: int = 16) -> list[Image.Image]:
    H, W = ep.obstacles.shape
    top = 18
    base = Image.new("RGB", (W * cell, H * cell + top), "white")
    draw = ImageDraw.Draw(base)
    for r in range(H):
        for c in range(W):
            fill = (127, 140, 141) if ep.obstacles[r, c] else (244, 246, 247)
            draw.rectangle([c * cell, top + r * cell, (c + 1) * cell - 1, top + (r + 1) * cell - 1], fill=fill)
    pad = cell * 0.12
    frames = []
    for k in range(ep.frames):
        img = base.copy()
        d = ImageDraw.Draw(img)
        d.text((3, 3), f"step {k}/{ep.frames - 1}", fill="black")
        for i, (gr, gc) in enumerate(ep.goals[k]):
            box = [gc * cell + pad, top + gr * cell + pad, (gc + 1) * cell - pad, top + (gr + 1) * cell - pad]
            d.ellipse(box, outline=colour(i), width=2)
        for i, (r, c) in enumerate(ep.positions[k]):
            if ep.active[k, i] or (k and ep.active[k - 1, i]):
                d.ellipse([c * cell + pad, top + r * cell + pad, (c + 1) * cell - pad, top + (r + 1) * cell - pad],
                          fill=colour(i))  # fmt: skip
        frames.append(img)
    return frames


def write_gif(ep: Episode, path: str | Path, ms_per_step: int = 150, **kwargs) -> Path:
    path = Path(path)
    frames = episode_frames(ep, **kwargs)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=ms_per_step, loop=0, optimize=False)
    return path
