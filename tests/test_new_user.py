"""What a new user trips on, row by row: each row's command gives a one-line error (exit 2) before any
work and touches no file, or does what the README says it does."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ROOT, assert_refused, snapshot, srmt

SPARSE = ROOT / "checkpoints" / "srmt-sparse-seed1.pt"
LIFELONG = ROOT / "checkpoints" / "srmt-lifelong-mazes.pt"


def setup_files(tmp: Path) -> None:
    (tmp / "no_metrics.json").write_text('[{"metrics": {}}]')
    (tmp / "no_length.json").write_text(json.dumps([{"metrics": {"CSR": 1.0}, "algorithm": "SRMT",
                                                     "env_grid_search": {"map_name": "x", "seed": 0}}]))  # fmt: skip
    (tmp / "latin1.map").write_bytes(b"a..\n.#\xff\n..A\n")
    policies = tmp / "policies"
    policies.mkdir()
    for name in ("one.pt", "two.pt"):
        shutil.copyfile(SPARSE, policies / name)


# (arguments, text the single error line must hold)
ERROR_ROWS = [
    # 2: a checkpoint on the wrong task is refused before any episode, naming what fits
    (["eval", "--checkpoint", str(LIFELONG), "--lengths", "5", "--out", "r.json"], "cannot play bottleneck (radius 2"),
    (
        ["eval", "--checkpoint", str(SPARSE), "--suite", "validation-mazes", "--out", "r.json"],
        "it fits bottleneck-test",
    ),
    (["render", "--checkpoint", str(LIFELONG), "--out", "x.svg"], "it fits lifelong-mazes"),
    (["analyze-memory", "--checkpoint", str(LIFELONG), "--out", "m"], "cannot play bottleneck"),
    # 4: malformed records name the file and the entry
    (["report", "no_metrics.json"], "no_metrics.json entry 0: no metrics"),
    (["plot", "no_length.json"], "no_length.json entry 0: env_grid_search needs map_name and corridor_length"),
    # 5: sizes that cannot fit are refused with the limit
    (["eval", "--scripted", "random", "--lengths", "5,100000000"], "lengths: at most 100,000 cells"),
    (["render", "--scripted", "random", "--length", "100000000", "--out", "x.svg"], "at most 100,000 cells"),
    (["analyze-memory", "--checkpoint", str(SPARSE), "--agents", "100000"], "agents: an even number from 2 to 16"),
    (["analyze-memory", "--checkpoint", str(SPARSE), "--seeds", "100000000"], "seeds: from 1 to 1,000 per length"),
    # 6: a suite can be narrowed, and a narrowing the suite cannot give is an error
    (["eval", "--scripted", "pibt", "--suite", "lifelong-mazes", "--agents", "7"], "agents: the suite has no 7"),
    (["eval", "--scripted", "pibt", "--suite", "lifelong-mazes", "--maps", "120-130"], "maps: the suite has no 128"),
    # 8: messages that explain themselves
    (
        ["eval", "--checkpoint", "policies"],
        "is not a run folder (no ckpt_<update>.pt in it or in its checkpoints/) but holds 2 .pt files",
    ),
    (
        ["render", "--scripted", "random", "--map", "latin1.map", "--out", "x.svg"],
        "map: latin1.map is not a text map (byte 0xff at offset 6",
    ),
    # 9: malformed lists and unknown names, even where a flag would go unused
    (["sweep", "--seeds", "1,,2", "--dry-run"], "seeds: expected a comma-separated list like a,b without empty items"),
    (["sweep", "--cores", "srmt,", "--dry-run"], "cores: expected a comma-separated list"),
    (["sweep", "--algos", "qplex", "--cores", "lstm", "--dry-run"], "cores: unknown lstm"),
    (["bench", "env", "--cores", "lstm"], "cores: bench env measures no policy"),
    (["bench", "env", "--preset", "smoke"], "preset: bench env has fixed configurations"),
    (["bench", "train", "--preset", "nope"], "preset: unknown name"),
    (["eval", "--scripted", "random", "--lengths", "5,5"], "lengths: 5 given more than once"),
    (["eval", "--scripted", "random", "--lengths", "5", "--suite", "crowd-test"], "give --lengths"),
    (["report", "no_metrics.json", "--compare", "SRMT,"], "compare: expected a comma-separated list"),
    (["report", "no_metrics.json", "--metric", "CSR,,SoC"], "metric: expected a comma-separated list"),
    (["quickstart", "--cores", "srmt,lstm"], "cores: unknown lstm"),
    (["train", "--preset", "smoke", "--total-steps", "2.5"], "argument --total-steps: invalid count value: '2.5'"),
    (["sweep", "--total-steps", "1e-3", "--dry-run"], "argument --total-steps: invalid count value"),
    (["curves", "x.json", "--metric", "nope"], "argument --metric: invalid choice: 'nope'"),
]
if not torch.cuda.is_available():
    ERROR_ROWS.append((["bench", "env", "--device", "cuda"], "device: cuda was asked for but torch sees no CUDA"))


@pytest.mark.parametrize("args,message", ERROR_ROWS, ids=[" ".join(r[0][:2]) + f" #{i}" for i, r in
                                                           enumerate(ERROR_ROWS)])  # fmt: skip
def test_bad_input_is_one_line_before_any_work(tmp_path, args, message):
    setup_files(tmp_path)
    assert_refused(args, message, tmp_path)


def test_help_and_version_do_not_import_torch(tmp_path):
    import srmt

    probe = ("import sys\nfrom srmt.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
             "print('TORCH' if 'torch' in sys.modules else 'NO-TORCH')")  # fmt: skip
    for args in (["--help"], ["train", "--help"], ["eval", "--help"], ["sweep", "--help"], ["--version"]):
        proc = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, cwd=tmp_path,
                              timeout=120)  # fmt: skip
        assert proc.stdout.strip().splitlines()[-1] == "NO-TORCH", (args, proc.stdout)
    version = srmt_out("--version", cwd=tmp_path)
    assert version.strip() == f"srmt {srmt.__version__}"


def srmt_out(*args: str, cwd: Path) -> str:
    proc = srmt(*args, cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_step_counts_take_the_docs_notation(tmp_path):
    cfg = json.loads(srmt_out("train", "--preset", "smoke", "--total-steps", "2e7", "--print-config", cwd=tmp_path))
    assert cfg["total_steps"] == 20_000_000


def test_resume_of_a_finished_run_says_so_and_touches_nothing(tmp_path):
    run = ["train", "--preset", "smoke", "--total-steps", "5120", "--log-every", "5", "--out", "run"]
    first = srmt(*run, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert "to go at" in first.stderr  # the duration, at the first log line
    before = snapshot(tmp_path / "run")
    again = srmt("train", "--out", "run", "--resume", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "is finished (5,120 of 5,120 agent-steps); nothing to do" in again.stderr
    assert again.stdout == ""
    assert snapshot(tmp_path / "run") == before
    longer = srmt("train", "--out", "run", "--resume", "--total-steps", "1e4", "--print-config", cwd=tmp_path)
    assert json.loads(longer.stdout)["total_steps"] == 10_000


def test_curves_names_the_runs_it_leaves_out(tmp_path):
    base = {"regime": "ours", "reward": "sparse", "algorithm": "SRMT", "core": "srmt"}
    with_curve = {**base, "name": "ours-sparse-srmt-s1", "seed": 1,
                  "train_map_curve": {"agent_steps": [0, 10], "CSR": [0.0, 1.0], "ISR": [0.0, 1.0]}}  # fmt: skip
    without = {**base, "name": "ours-sparse-srmt-s2", "seed": 2}
    no_entropy = {**with_curve, "name": "ours-sparse-srmt-s3", "seed": 3}
    for s in (with_curve, without, no_entropy):
        (tmp_path / f"{s['name']}.json").write_text(json.dumps(s))
    names = sorted(str(p.name) for p in tmp_path.glob("*.json"))
    proc = srmt("curves", *names, "--out", "figs", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "left out 1 of 3 runs whose summary holds no curve" in proc.stderr
    assert "ours-sparse-srmt-s2" in proc.stderr
    proc = srmt("curves", *names, "--out", "figs", "--metric", "entropy", cwd=tmp_path)
    assert proc.returncode == 2  # no run has an entropy curve
    assert (
        "whose curve has no entropy (not logged by that run): ours-sparse-srmt-s1, ours-sparse-srmt-s3" in proc.stderr
    )


def test_eval_narrows_a_suite_to_agents_and_maps(tmp_path):
    proc = srmt("eval", "--scripted", "path_following", "--suite", "validation-mazes", "--agents", "8,16", "--maps",
                "3-5", "--out", "r.json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    records = json.loads((tmp_path / "r.json").read_text())
    grid = sorted((r["env_grid_search"]["num_agents"], r["env_grid_search"]["map_name"]) for r in records)
    assert [n for n, _ in grid] == [8, 8, 8, 16, 16, 16]
    assert {m for _, m in grid} == {f"validation-mazes-seed-{s:03d}" for s in (3, 4, 5)}


def test_interrupted_eval_keeps_the_finished_episodes(tmp_path):
    """Ctrl-C during the second of two passes (40 episodes each, corridors of 50-300 cells): the previous
    results file stays as it was, and the finished episodes (the whole first pass, some of the second) are
    kept beside it."""
    (tmp_path / "r.json").write_text("[]")
    # SIGINT back to its default in the child: a test run started in the background of a script inherits
    # SIGINT ignored, and Python then never turns it into KeyboardInterrupt (seen in a CI run).
    proc = subprocess.Popen([sys.executable, "-m", "srmt", "eval", "--checkpoint", str(SPARSE), str(SPARSE),
                             "--lengths", "50,100,200,300", "--out", "r.json"], cwd=tmp_path,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    seen, deadline = "", time.time() + 600
    while "40 episodes in" not in seen and time.time() < deadline and proc.poll() is None:
        seen += proc.stderr.read(1)  # the first pass is done; the second runs as long
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in seen + err
    assert (tmp_path / "r.json").read_text() == "[]" and not list(tmp_path.glob("*.tmp"))
    kept = json.loads((tmp_path / "r.partial.json").read_text())
    assert 40 <= len(kept) < 80 and "finished episodes are in r.partial.json" in err
    assert len({(r["env_grid_search"]["corridor_length"], r["env_grid_search"]["seed"]) for r in kept[:40]}) == 40


def test_sweep_dry_run_speaks_before_it_measures(tmp_path):
    """The grid and the notice of the measurement come at once; the estimate follows the measurement."""
    proc = subprocess.Popen([sys.executable, "-m", "srmt", "sweep", "--cores", "srmt,rmt", "--rewards", "sparse",
                             "--seeds", "1", "--regimes", "ours", "--dry-run"], cwd=tmp_path,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    start = time.perf_counter()
    lines = []
    for line in proc.stdout:
        lines.append((time.perf_counter() - start, line))
    proc.wait(timeout=120)
    assert proc.returncode == 0
    notice = next(t for t, line in lines if line.startswith("measuring the training speed"))
    estimate = next(t for t, line in lines if line.startswith("estimated total"))
    assert notice < estimate / 2, lines  # not all printed at the end (as a buffered pipe did)


def test_text_matches_what_srmt_has():
    from srmt.config import PRESETS, REWARD_NAMES
    from srmt.models.policy import ActorCritic, parameter_count
    from srmt.training import policy_from_checkpoint

    # the models table shows the shipped lifelong policy's size
    table = srmt_out("models", cwd=ROOT).splitlines()
    column = table[0].split().index("lifelong")
    srmt_row = next(line.split() for line in table if line.startswith("srmt "))
    shipped, _ = policy_from_checkpoint(torch.load(LIFELONG, weights_only=True))
    assert int(srmt_row[column].replace(",", "")) == parameter_count(shipped)
    assert parameter_count(ActorCritic(PRESETS["lifelong-mazes-small"].model)) == parameter_count(shipped)
    assert all(f"crowd-{r}" in PRESETS for r in REWARD_NAMES)
    curves_help = srmt_out("curves", "--help", cwd=ROOT)
    assert "entropy" in curves_help and "lr" in curves_help
    # help texts and docs say what they mean instead of citing files and issues the repository lacks
    cited = re.compile(r"\bSPEC\b|\bissue \d+|DESIGN\.md")
    texts = [*ROOT.joinpath("srmt").rglob("*.py"), ROOT / "README.md", *ROOT.joinpath("docs").glob("*.md")]
    offenders = [str(p.relative_to(ROOT)) for p in texts if cited.search(p.read_text())]
    assert offenders == []


def test_warehouse_goal_sequences_are_pogemas():
    """POGEMA draws the warehouse's next goal from its listed targets and compares it with the agent's
    padded position, so a goal can repeat; ours must draw the same sequences, to the end of a 256-step
    episode of the benchmark (41-123 of 128 episodes per N differed while we redrew repeats)."""
    pogema = pytest.importorskip("pogema")
    from srmt.tasks import Case, case_layout
    from srmt.tasks.benchmark_maps import WFI_WAREHOUSE

    for seed in range(4):
        for agents in (32, 192):
            lay = case_layout(Case(0, seed, 256, agents, "lifelong-warehouse"))
            gc = pogema.GridConfig(map=WFI_WAREHOUSE, num_agents=agents, seed=seed, on_target="restart",
                                   collision_system="soft", obs_radius=5, max_episode_steps=256)  # fmt: skip
            env = pogema.pogema_v0(grid_config=gc)
            env.reset()
            for i, seq in enumerate(env.unwrapped.get_lifelong_targets_xy(ignore_borders=True)):
                np.testing.assert_array_equal(lay.goals[i, : len(seq)], np.asarray(seq), err_msg=f"{seed} {agents}")


# What the tour test adds to a README line so that the whole tour runs in minutes: tiny budgets only,
# nothing that changes what the line does.
TINY = {"train": ["--total-steps", "8192", "--eval-every", "1", "--eval-seeds", "1"],
        "sweep": ["--total-steps", "8192"], "bench": ["--seconds", "0.2"]}  # fmt: skip


def tour_lines() -> list[list[str]]:
    import shlex

    text = (ROOT / "README.md").read_text()
    block = text.split("## A short tour", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


@pytest.mark.slow
def test_the_readme_tour_runs_in_order_on_a_fresh_checkout(tmp_path):
    (tmp_path / "checkpoints").symlink_to(ROOT / "checkpoints")
    lines = tour_lines()
    assert len(lines) >= 15 and all(line[0] == "srmt" for line in lines)
    for line in lines:
        proc = srmt(*line[1:], *TINY.get(line[1], []), cwd=tmp_path, timeout=1800)
        assert proc.returncode == 0, (line, proc.stderr[-2000:])
    # everything the tour wrote is under the two folders that git ignores
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoints", "runs", "tour"]
    ignored = (ROOT / ".gitignore").read_text().split()
    assert "runs/" in ignored and "/tour/" in ignored


def test_results_text_agrees_with_its_records():
    """Cells of docs/RESULTS.md that an independent recomputation found wrong, recomputed here from the
    records they cite."""
    from srmt.eval.results import paired_test, read_results, seed_means
    from srmt.eval.stats import mean_ci

    text = (ROOT / "docs" / "RESULTS.md").read_text()
    records = ROOT / "docs" / "results" / "fig2"

    def cell(regime: str, reward: str, core: str) -> str:
        recs = read_results(sorted(records.glob(f"records/{regime}-{reward}-{core}-s*.json.gz")))
        seeds = list(next(iter(seed_means(recs, "CSR").values())).values())
        mean, lo, hi = mean_ci(seeds)
        return "| " + " | ".join(f"{v:.3f}" for v in seeds) + f" | {mean:.3f} ± {(hi - lo) / 2:.3f} |"

    for regime, reward, core in (("paper", "sparse", "attention"), ("paper", "sparse", "gru"),
                                 ("paper", "directional", "rmt")):  # fmt: skip
        assert cell(regime, reward, core) in text, (regime, reward, core)
    ours = read_results(sorted(records.glob("records/ours-sparse-*.json.gz")))
    lowest = min(paired_test(ours, "SRMT", b, "CSR")["pvalue"] for b in ("RMT", "ATTENTION", "GRU", "EMPTY"))
    assert f"p ≥ {lowest:.3f} everywhere" in text
    curve = json.loads((records / "summary" / "paper-sparse-empty-s3.json").read_text())["train_map_curve"]["CSR"]
    assert " → ".join(f"{v:.2f}" for v in curve[-6:-1]) in text  # the last five evaluations but the final one
