"""The unseen geometries (suite bottleneck-shapes): every instance solvable by both agents, the same per
seed, played identically in real pogema, and broken down by family in records, reports and plots."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from srmt.eval.results import case_records, markdown_report
from srmt.eval.runner import evaluate
from srmt.eval.suites import suite_cases
from srmt.tasks import case_layout
from srmt.tasks.shapes import FAMILIES, passage_cells, shape_grid, shape_layout


def _reachable(free: np.ndarray, start, goal) -> int | None:
    """Moves from start to goal on ``free`` by BFS (None: unreachable), independent of srmt's paths."""
    dist = {tuple(start): 0}
    queue = deque([tuple(start)])
    while queue:
        r, c = queue.popleft()
        if (r, c) == tuple(goal):
            return dist[(r, c)]
        for q in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= q[0] < free.shape[0] and 0 <= q[1] < free.shape[1] and free[q] and q not in dist:
                dist[q] = dist[(r, c)] + 1
                queue.append(q)
    return None


def test_the_suite_has_every_family_length_and_seed_and_each_instance_is_solvable():
    cases = suite_cases("bottleneck-shapes")
    assert len(cases) == 5 * 4 * 10 and {c.task for c in cases} == {f"shapes-{f}" for f in FAMILIES}
    for case in cases:
        layout = case_layout(case)
        free = ~layout.obstacles
        for start, goal in zip(layout.starts, layout.goals[:, 0]):
            moves = _reachable(free, start, goal)
            assert moves is not None and moves < case.max_steps / 2, case
        assert case.max_steps == 2 * passage_cells(case.task.removeprefix("shapes-"), case.length) + 100


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_is_its_shape_and_the_same_per_seed(family):
    grid, top, bottom = shape_grid(family, 20)
    band = ~grid[top : top + 20]
    per_row = band.sum(1)
    if family == "zigzag":  # turns of five cells every four rows, one cell wide elsewhere
        assert sorted(set(per_row.tolist())) == [1, 5] and passage_cells(family, 20) == 20 + 4 * 4
    elif family == "parallel":  # a straight corridor and a longer one
        assert band[:, 1].all() and set(per_row.tolist()) == {2, 4} and passage_cells(family, 20) == 20
    elif family in ("bay", "branch"):
        extra = {"bay": 2, "branch": 4}[family]
        assert per_row.tolist() == [1] * 10 + [extra] + [1] * 9 and band[:, 4].all()
    else:
        assert (top, bottom) == (2, 5) and (per_row == 1).all()
    a, b = shape_layout(family, 20, 7, 200), shape_layout(family, 20, 7, 200)
    assert (a.starts == b.starts).all() and (a.goals == b.goals).all()
    c = shape_layout(family, 20, 8, 200)
    assert not ((a.starts == c.starts).all() and (a.goals == c.goals).all())
    with pytest.raises(ValueError, match="family: unknown shape"):
        shape_grid("spiral", 5)


def test_records_replay_identically_in_real_pogema_and_report_by_family(tmp_path):
    pytest.importorskip("pogema")
    import torch

    from srmt.eval.runner import evaluate_in_pogema
    from srmt.models.config import ModelConfig
    from srmt.models.policy import ActorCritic

    torch.manual_seed(3)
    policy = ActorCritic(ModelConfig(core="srmt")).eval()
    cases = [c for c in suite_cases("bottleneck-shapes") if c.length == 5 and c.seed == 0]
    ours = evaluate(cases, policy)
    theirs = evaluate_in_pogema(cases, policy)
    for a, b in zip(ours, theirs):
        for key in ("CSR", "ISR", "ep_length"):
            assert a[key] == pytest.approx(b[key]), (key, a, b)
    records = case_records(cases, ours, algorithm="SRMT", suite="bottleneck-shapes", reward="sparse")
    assert {r["env_grid_search"]["family"] for r in records} == set(FAMILIES)
    report = markdown_report(records)
    assert "| family |" in report and all(f"| {f} |" in report for f in FAMILIES)
    other = case_records(cases, theirs, algorithm="GRU", suite="bottleneck-shapes", reward="sparse")
    tests = markdown_report(records + other, ("SRMT", "all")).split("Family `")[1:]  # the tests per family
    assert [t.split("`")[0] for t in tests] == sorted(FAMILIES) and all("| GRU | 1 |" in t for t in tests)
    from srmt.eval.plots import generalisation

    assert [p.name for p in generalisation(records, tmp_path)] == ["shapes_scores_by_family.png",
                                                                   "shapes_scores_by_family.svg"]  # fmt: skip
