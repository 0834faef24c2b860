"""Episode pictures: the animated SVG and the GIF of a scripted episode."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest
import torch
from conftest import ROOT
from PIL import Image

from srmt.models import ActorCritic, ModelConfig
from srmt.viz.render import render_episode, write_episode

SVG = "{http://www.w3.org/2000/svg}"


def test_svg_has_one_animated_circle_per_agent_and_every_frame(tmp_path):
    ep = render_episode(scripted="path_following", length=5, seed=0)
    assert ep.frames == 111  # path following deadlocks: the episode runs to its limit 2 * 5 + 100
    root = ET.parse(write_episode(ep, tmp_path / "e.svg")).getroot()
    agents = [c for c in root.iter(f"{SVG}circle") if c.get("class") == "agent"]
    assert len(agents) == 2
    for circle in agents:
        animations = {a.get("attributeName"): a.get("values").split(";") for a in circle.iter(f"{SVG}animate")}
        assert set(animations) == {"cx", "cy", "opacity"}
        assert all(len(v) == ep.frames for v in animations.values())
    counters = [t for t in root.iter(f"{SVG}text") if t.get("class") == "step"]
    assert len(counters) == ep.frames and counters[-1].text == f"step {ep.frames - 1}/{ep.frames - 1}"


def test_gif_frame_count_and_agent_shown_on_its_arrival_frame(tmp_path):
    ep = render_episode(scripted="path_following", map_text="a..A\n....\nB..b", max_steps=20)
    assert ep.metrics["CSR"] == 1.0 and ep.frames == 4  # both walk three cells, no conflict
    path = write_episode(ep, tmp_path / "e.gif")
    assert Image.open(path).n_frames == ep.frames
    svg = ET.parse(write_episode(ep, tmp_path / "e.svg")).getroot()
    opacity = [a for a in svg.iter(f"{SVG}animate") if a.get("attributeName") == "opacity"][0]
    assert opacity.get("values").split(";") == ["1", "1", "1", "1"]  # shown on its arrival frame


def test_policy_episode_records_memory():
    torch.manual_seed(0)
    ep = render_episode(policy=ActorCritic(ModelConfig(core="srmt")), length=3, seed=1)
    assert ep.memories is not None and ep.memories.shape == (ep.frames - 1, 2, 16)


def test_memory_analysis_of_a_crowd_counts_every_pair_and_compares_rooms(tmp_path):
    from srmt.viz.memory import analyze_memory, memory_distances

    torch.manual_seed(0)
    policy = ActorCritic(ModelConfig(core="srmt"))
    cos, grid, same = memory_distances(policy, [3], range(2), agents=4)
    assert len(cos) == len(grid) == len(same) > 0 and same.dtype == bool
    assert ((cos >= 0) & (cos <= 2)).all() and (grid >= 1).all()  # two active agents never share a cell
    ep = render_episode(policy=policy, length=3, seed=0, agents=4)
    assert ep.memories.shape[1:] == (4, 16) and ep.positions.shape[1] == 4
    summary = analyze_memory(policy, tmp_path, lengths=[3], seeds=range(2), agents=4)
    assert summary["agents"] == 4 and {"same_room_mean", "mannwhitney_p"} <= set(summary)
    assert summary["steps"] == len(cos) and (tmp_path / "memory_vs_distance.png").exists()


def test_lifelong_episode_renders_with_moving_goals(tmp_path):
    ep = render_episode(scripted="pibt", suite="lifelong-mazes", seed=3, agents=16, max_steps=40)
    assert ep.positions.shape == ep.goals.shape == (41, 16, 2) and "avg_throughput" in ep.metrics
    reached = ep.metrics["avg_throughput"] * 40
    changed = int((ep.goals[1:] != ep.goals[:-1]).any(-1).sum())
    assert reached == pytest.approx(changed)  # a goal moves on exactly when its agent reaches it
    svg = write_episode(ep, tmp_path / "maze.svg").read_text()
    assert svg.count("<circle") == 32 and svg.count('attributeName="cx"') > 16  # agents, and goals that move


def test_a_follower_policy_renders_with_its_own_observation_and_through_the_shield():
    """The engine shows what the checkpoint was trained to see (FollowerLite: the planner's path, 2 channels;
    the srmt observation has 3 and its network would refuse them), and the shield plays the same policy."""
    from srmt.checkpoint import load_checkpoint
    from srmt.eval.runner import engine_observation
    from srmt.training import policy_from_checkpoint

    policy, _ = policy_from_checkpoint(load_checkpoint(ROOT / "checkpoints" / "follower-lite-published.pt"))
    assert engine_observation(policy) == "follower" and engine_observation(None, "pibt-follower") == "follower"
    plain = render_episode(policy=policy, suite="lifelong-mazes", seed=3, agents=32, max_steps=30, greedy=True)
    shielded = render_episode(policy=policy, suite="lifelong-mazes", seed=3, agents=32, max_steps=30, greedy=True,
                              shield="pibt")  # fmt: skip
    assert plain.positions.shape == shielded.positions.shape == (31, 32, 2)
    assert plain.metrics["avg_throughput"] > 0 and not (plain.positions == shielded.positions).all()
    for t in range(1, 31):  # under the shield no two agents ever share a cell
        cells = {tuple(p) for p in shielded.positions[t].tolist()}
        assert len(cells) == 32
