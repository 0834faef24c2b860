"""Evaluation records in pogema-toolbox's format, their files, and the per-method summaries.

A record: ``{"metrics": {CSR, ISR, SoC, ...}, "env_grid_search": {"map_name", "corridor_length",
"seed"}, "algorithm": name, ...}`` plus srmt's own keys ``suite``, ``reward``, ``train_seed``,
``checkpoint``, ``greedy``, ``backend``.
"""

from __future__ import annotations

import csv
import gzip
import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .stats import mean_ci, wilcoxon

SUMMARY_METRICS = ("CSR", "ISR", "SoC")


def make_record(metrics: dict, length: int, seed: int, *, agents: int = 2, task: str = "bottleneck", **meta) -> dict:
    """A pogema-toolbox record; its ``env_grid_search`` is the task's (``Task.record_grid``): crowd and
    lifelong episodes also name their number of agents (``num_agents``), lifelong ones their benchmark
    map, as the benchmark's own records do."""
    from ..tasks import Case, get_task

    grid = get_task(task).record_grid(Case(length, seed, 0, agents, task))
    return {"metrics": metrics, "env_grid_search": grid, **meta}


def case_records(cases: Sequence, results: Sequence[dict], **meta) -> list[dict]:
    """One record per evaluated case (a ``Case`` and its metrics), each with the fields ``meta``
    (algorithm, suite, reward, ...): what ``srmt eval``, the sweep and the quickstart all write."""
    return [make_record(m, c.length, c.seed, agents=c.agents, task=c.task, **meta) for c, m in zip(cases, results)]


def write_results(
    records: list[dict], path: str | Path, indent: int | None = 1, csv_too: bool = True
) -> tuple[Path, Path | None]:
    """The records as JSON, gzip-compressed where ``path`` ends in ``.json.gz`` (records of a sweep: a
    tenth of the size), written atomically (a kill leaves the previous file intact), and a CSV beside
    it unless ``csv_too`` is False."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    data = json.dumps(records, indent=indent).encode()
    tmp.write_bytes(gzip.compress(data, mtime=0) if path.name.endswith(".gz") else data)  # mtime 0: same bytes
    tmp.replace(path)
    if not csv_too:
        return path, None
    csv_path = path.with_name(path.name.removesuffix(".gz")).with_suffix(".csv")
    keys = sorted({k for r in records for k in r["metrics"]})
    # Corridor records as before (length, [agents], seed); lifelong ones by benchmark map and agents.
    grid = [k for k in ("corridor_length", "num_agents", "seed") if any(k in r["env_grid_search"] for r in records)]
    if "corridor_length" not in grid:
        grid = ["map_name", *grid]
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["algorithm", "reward", "train_seed", *grid, *keys])
        for r in records:
            g = r["env_grid_search"]
            w.writerow([r["algorithm"], r.get("reward", ""), r.get("train_seed", ""), *(g.get(k, "") for k in grid),
                        *(r["metrics"].get(k, "") for k in keys)])  # fmt: skip
    return path, csv_path


def load_json(path: str | Path):
    """A JSON file, or a gzip-compressed one (``.gz``)."""
    path = Path(path)
    raw = path.read_bytes()
    return json.loads(gzip.decompress(raw) if path.name.endswith(".gz") else raw)


def record_problem(r: object) -> str:
    """What makes ``r`` no evaluation record, or "" for a good one: a record needs ``metrics`` (names to
    numbers), ``env_grid_search`` (with ``map_name`` and a ``corridor_length`` or ``num_agents``) and
    ``algorithm``."""
    if not isinstance(r, dict):
        return f"expected a record (an object), got {type(r).__name__}"
    metrics, grid = r.get("metrics"), r.get("env_grid_search")
    if not isinstance(metrics, dict) or not metrics:
        return "no metrics (a record needs metrics, env_grid_search and algorithm)"
    bad = [k for k, v in metrics.items() if isinstance(v, bool) or not isinstance(v, (int, float))]
    if bad:
        return f"metric {bad[0]!r} is {metrics[bad[0]]!r}, not a number"
    if not isinstance(grid, dict):
        return "no env_grid_search (a record needs metrics, env_grid_search and algorithm)"
    if "map_name" not in grid or not ("corridor_length" in grid or "num_agents" in grid):
        return "env_grid_search needs map_name and corridor_length or num_agents"
    if not isinstance(r.get("algorithm"), str) or not r["algorithm"]:
        return "no algorithm name"
    return ""


def read_results(paths: Sequence[str | Path]) -> list[dict]:
    records = []
    for p in paths:
        try:
            data = load_json(p)
        except FileNotFoundError:
            raise ValueError(f"results: {p} does not exist") from None
        except json.JSONDecodeError as err:
            raise ValueError(f"results: {p} is not JSON ({err.msg} at line {err.lineno})") from None
        except (OSError, EOFError, UnicodeDecodeError) as err:  # a .gz that is not gzip, or is cut short
            raise ValueError(f"results: cannot read {p}: {err}") from None
        if not isinstance(data, list):
            raise ValueError(f"results: {p} is not a list of evaluation records")
        for i, r in enumerate(data):
            problem = record_problem(r)
            if problem:
                raise ValueError(f"results: {p} entry {i}: {problem}")
        records.extend(data)
    if not records:
        raise ValueError(f"results: no records in {', '.join(map(str, paths))}; nothing to report")
    suites = sorted({str(r.get("suite")) for r in records})
    if len(suites) > 1:
        mixed = ", ".join(suites)
        raise ValueError(f"results: records of different suites mixed ({mixed}); report one suite at a time")
    return records


def _key(r: dict) -> tuple[str, str]:
    return r["algorithm"], str(r.get("reward", ""))


def axis_of(records: list[dict]) -> str:
    """What the rows of a table and the x axis of a plot run over: the family for unseen geometries, the
    number of agents for crowd records, the corridor length otherwise."""
    for key in ("family", "num_agents"):
        if records and all(key in r["env_grid_search"] for r in records):
            return key
    return "corridor_length"


def summarize(records: list[dict], metrics: Sequence[str] = SUMMARY_METRICS, by: str | None = None) -> dict:
    """For each (algorithm, reward) and corridor length (and ``"all"``), each metric's mean and 95%
    interval over training seeds (each seed's mean over its test episodes first); with a single
    training seed, over the test episodes. A metric that no record of a group holds (POGEMA's own
    metrics have no SoC, say) is None there."""
    by = by or axis_of(records)
    groups: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in records:
        L = r["env_grid_search"][by]
        for where in (L, "all"):
            groups[_key(r)][where][r.get("train_seed", 0)].append(r)
    out: dict = {}
    for key, by_length in groups.items():
        out[key] = {}
        for L, by_seed in by_length.items():
            row = {}
            for m in metrics:
                having = {seed: [r["metrics"][m] for r in rs if m in r["metrics"]] for seed, rs in by_seed.items()}
                having = {seed: v for seed, v in having.items() if v}
                if not having:
                    row[m] = None
                elif len(having) > 1:
                    row[m] = mean_ci([float(np.mean(v)) for v in having.values()])
                else:
                    row[m] = mean_ci([x for v in having.values() for x in v])
            row["train_seeds"] = len(by_seed)
            out[key][L] = row
    return out


def paired_test(records: list[dict], a: str, b: str, metric: str = "CSR") -> dict:
    """Wilcoxon signed-rank test of methods ``a`` vs ``b`` on ``metric``, paired on the test episode
    (its ``env_grid_search``: map, agents, seed), each pair's values averaged over training seeds."""
    cells: dict = defaultdict(lambda: defaultdict(list))
    for r in records:
        g = r["env_grid_search"]
        if metric in r["metrics"]:
            cells[r["algorithm"]][tuple(sorted(g.items()))].append(r["metrics"][metric])
    if not cells:
        found = sorted({m for r in records for m in r["metrics"]})
        raise ValueError(f"metric: no record has {metric!r}; the records have {', '.join(found) or 'no metrics'}")
    for name in (a, b):
        if name not in cells:
            raise ValueError(f"compare: no records of algorithm {name!r}; found {', '.join(sorted(cells))}")
    common = sorted(set(cells[a]) & set(cells[b]))
    xa = [float(np.mean(cells[a][k])) for k in common]
    xb = [float(np.mean(cells[b][k])) for k in common]
    means = {"mean_a": float(np.mean(xa)) if xa else float("nan"), "mean_b": float(np.mean(xb)) if xb else float("nan")}
    return {"a": a, "b": b, "metric": metric, "pairs": len(common), **means, **wilcoxon(xa, xb)}


def tables(summary: dict) -> list[tuple[str, list[tuple[str, str]]]]:
    """(reward, methods) per table: one table per training reward; methods without a reward (the
    scripted baselines) join every table as its floor."""
    rewards = sorted({k[1] for k in summary if k[1]}) or [""]
    floor = sorted(k for k in summary if not k[1])
    return [(r, sorted(k for k in summary if k[1] == r) + (floor if r else [])) for r in rewards]


def table_metrics(records: list[dict]) -> tuple[str, ...]:
    """CSR, ISR and SoC; lifelong records have throughput instead."""
    return SUMMARY_METRICS if any("CSR" in r["metrics"] for r in records) else ("avg_throughput",)


# Package data, so that an installed srmt has it too
PUBLISHED_FILE = Path(__file__).resolve().parent / "data" / "pogema-benchmark-published.json"
PUBLISHED_SHOWN = ("RHCR", "Follower", "MATS-LP", "QPLEX", "MAMBA")


def published_columns(records: list[dict], names: Sequence[str] = PUBLISHED_SHOWN, path: Path = PUBLISHED_FILE):
    """The POGEMA benchmark's published mean throughput per N for the suite of lifelong ``records``:
    [(name, {N: mean})]; empty for other suites or without the data file."""
    suite = str(records[0].get("suite", "")) if records else ""
    if not path.exists():
        return []
    sets = json.loads(path.read_text())["sets"].get(suite, {})  # the benchmark's lifelong sets only
    if not sets:
        return []
    from ..tasks import map_set

    total = len(map_set(suite).seeds)  # episodes per N of the suite
    columns = []
    for name in (n for n in names if n in sets):
        # a published mean over fewer episodes than the suite's (MATS-LP's warehouse: 50 of 128) says so
        counts = {v["maps"] for v in sets[name].values()}
        label = name if counts == {total} else f"{name}, {'/'.join(map(str, sorted(counts)))} of {total} seeds"
        columns.append((label, {int(n): v["mean"] for n, v in sets[name].items()}))
    return columns


def seed_means(records: list[dict], metric: str) -> dict:
    """{(algorithm, reward): {training seed: mean of ``metric`` over that seed's test episodes}}."""
    values: dict = defaultdict(lambda: defaultdict(list))
    for r in records:
        if metric in r["metrics"]:
            values[_key(r)][r.get("train_seed", 0)].append(r["metrics"][metric])
    return {key: {seed: float(np.mean(v)) for seed, v in sorted(by_seed.items())} for key, by_seed in values.items()}


def _seed_table(records: list[dict], methods: list[tuple[str, str]], metric: str) -> list[str]:
    """Each method's test ``metric`` per training seed and their mean with its 95% interval over the
    seeds: every seed shown, so no seed can hide in a mean."""
    every = seed_means(records, metric)
    means = {m: every[m] for m in methods if len(every.get(m, {})) > 1}  # trained methods, not the floors
    seeds = sorted({s for row in means.values() for s in row})
    if not means:
        return []
    head = "| method | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |"
    lines = [
        f"{metric} per training seed (each over all of its test episodes):\n",
        head,
        "|" + "---|" * (len(seeds) + 2),
    ]
    for m, row in means.items():
        mean, lo, hi = mean_ci(list(row.values()))
        cells = [f"{row[s]:.3f}" if s in row else "" for s in seeds]
        lines.append(f"| {m[0]} | " + " | ".join(cells) + f" | {mean:.3f} ± {(hi - lo) / 2:.3f} |")
    return [*lines, ""]


def _short(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3f}"


def _compare_table(records: list[dict], a: str, others: list[str], metrics: Sequence[str]) -> list[str]:
    """Wilcoxon signed-rank tests of ``a`` against each of ``others`` on each metric (``paired_test``)."""
    lines = [f"| {a} vs | pairs | " + " | ".join(f"{m}: p (means)" for m in metrics) + " |",
             "|---|---|" + "---|" * len(metrics)]  # fmt: skip
    for b in others:
        tests = [paired_test(records, a, b, m) for m in metrics]
        cells = [f"{t['pvalue']:.2g} ({_short(t['mean_a'])} vs {_short(t['mean_b'])})" for t in tests]
        lines.append(f"| {b} | {tests[0]['pairs']} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def markdown_report(records: list[dict], compare: tuple[str, str] | None = None, metric: str = "CSR") -> str:
    """Tables of every method's means with 95% intervals (a lifelong suite also shows the benchmark's
    published throughputs, marked as such), each method's score per training seed, and optionally
    paired tests: ``compare`` = (a, b), or (a, "all") for a against every other method of a reward;
    ``metric`` may name several, comma-separated. Tests pair episodes within one training reward."""
    shown = table_metrics(records)
    published = published_columns(records)
    summary = summarize(records, shown)
    axis = {"num_agents": "N", "family": "family"}.get(axis_of(records), "L")
    metrics = [m.strip() for m in metric.split(",") if m.strip()]
    lines = []
    compared = False
    for reward, methods in tables(summary):
        title = f"reward `{reward}`" if reward else "results"
        lines.append(f"### {title}\n")
        head = f"| {axis} | " + " | ".join(f"{m[0]} {name}" for m in methods for name in shown)
        head += "".join(f" | {name} (published)" for name, _ in published) + " |"
        lines += [head, "|" + "---|" * (1 + len(shown) * len(methods) + len(published))]
        lengths = sorted({L for m in methods for L in summary[m] if L != "all"}) + ["all"]
        for L in lengths:
            cells = []
            for m in methods:
                row = summary[m].get(L)
                for name in shown:
                    if row is None or row[name] is None:
                        cells.append("\u2014" if row is not None else "")
                        continue
                    mean, lo, hi = row[name]
                    digits = {"SoC": 0, "avg_throughput": 3}.get(name, 2)
                    cells.append(f"{mean:.{digits}f} ± {(hi - lo) / 2:.{digits}f}")
            cells += [f"{values[L]:.3f}" if L in values else "" for _, values in published]
            lines.append(f"| {L} | " + " | ".join(cells) + " |")
        seeds = ", ".join(f"{m[0]}: {summary[m]['all']['train_seeds']}" for m in methods)
        lines.append(f"\nMean ± half-width of the 95% interval; training seeds per method: {seeds}.\n")
        if published:
            lines.append("(published): the POGEMA benchmark's released results (mean over the 128 maps), not rerun "
                         "here; source in srmt/eval/data/pogema-benchmark-published.json.\n")  # fmt: skip
        lines += _seed_table(records, methods, shown[0])
        names = [m[0] for m in methods]
        if compare and compare[0] in names and (compare[1] == "all" or compare[1] in names):
            subset = [r for r in records if str(r.get("reward", "")) in (reward, "")] if reward else records
            others = [n for n in names if n != compare[0]] if compare[1] == "all" else [compare[1]]
            lines.append(f"Wilcoxon signed-rank tests over the paired test episodes (each episode's value "
                         f"averaged over the training seeds), reward `{reward or '-'}`:\n")  # fmt: skip
            lines += _compare_table(subset, compare[0], others, metrics)
            if axis_of(subset) == "family":  # unseen geometries: the same tests within each family
                for family in sorted({r["env_grid_search"]["family"] for r in subset}):
                    lines.append(f"Family `{family}`:\n")
                    lines += _compare_table([r for r in subset if r["env_grid_search"]["family"] == family],
                                            compare[0], others, metrics)  # fmt: skip
            compared = True
    if compare and not compared:
        paired_test(records, compare[0], compare[1] if compare[1] != "all" else compare[0], metrics[0])  # names it
        raise ValueError(f"compare: {compare[0]} and {compare[1]} are never trained with the same reward")
    return "\n".join(lines)
