"""Plays one of the authors' checkpoints on Bottleneck test episodes with *their own* evaluation: their
``eval.py``'s registrations (environment ``Pogema-v0`` from their ``create_env_base``, algorithm
``AttnCoreMem`` with their inference and ``follower_preprocessor``, the maps of
``env/test-bottlenecks-9-31000.yaml``) and pogema-toolbox's ``evaluation`` on the environment block of
their ``experiments/sparse_rewards/sparse_rewards.yaml``, restricted to the corridors and seeds asked
for, run sequentially on one CPU thread. Run it from their checkout with their virtual environment:

    cd $AUTHORS/srmt && $AUTHORS/venv/bin/python /path/to/benchmarks/authors/eval_theirs.py \\
        RUN_DIR OUT.json [--lengths 3,10,50,100] [--seeds 0-9] [--checkpoint FILE.pth] [--pass-infos]

RUN_DIR is their run folder; without ``--checkpoint`` the newest ``checkpoint_*.pth`` in it is played
(their evaluation's ``latest``). OUT.json holds one record per episode in ``srmt eval``'s form (their
toolbox's ``{metrics, env_grid_search, algorithm}`` with our map names), so that ``srmt report ours.json
OUT.json --compare SRMT-authors,NAME`` tests the two evaluations against each other.

The toolbox's episode loop calls their ``act(obs)`` without the step's ``infos``, and their inference then
overwrites every agent's memory, a finished agent's too; in their training (sample-factory skips inactive
agents) and in their ``utils/eval_utils.py`` (which passes ``infos``) a finished agent's memory stays as it
was. ``--pass-infos`` plays the toolbox's episodes with the step's ``infos`` handed to ``act``.
"""

import argparse
import gzip
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compat  # noqa: E402,F401  (their code on torch 2.13 without CUDA)

sys.path.insert(0, os.getcwd())  # their checkout

import pogema_toolbox.evaluator  # noqa: E402  (their fork)
import yaml  # noqa: E402
from env.create_env import create_env_base  # noqa: E402  (theirs)
from pogema_toolbox.evaluator import evaluation  # noqa: E402
from pogema_toolbox.registry import ToolboxRegistry  # noqa: E402
from srmt.inference import AttnCoreMemInference, AttnCoreMemInferenceConfig  # noqa: E402  (theirs)
from srmt.preprocessing import follower_preprocessor  # noqa: E402  (theirs)
from srmt.training_config import EnvironmentBtlnck  # noqa: E402  (theirs)


def number_list(text: str) -> list[int]:
    """``3,10,50`` or ``0-9`` (or a mix) as the integers it names."""
    out = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        out += list(range(int(low), int(high or low) + 1))
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run_dir")
    parser.add_argument("out")
    parser.add_argument("--lengths", default="3,5,10,20,30,50,100,200", help="corridor lengths of their test maps")
    parser.add_argument("--seeds", default="0-9", help="test seeds (their grid: 0-9)")
    parser.add_argument("--checkpoint", help="a checkpoint file instead of the run's newest")
    parser.add_argument("--name", default="AttnCoreMem", help="algorithm name in the records")
    parser.add_argument(
        "--algo-seed",
        type=int,
        default=0,
        help="their inference's seed (the toolbox's default 0): "
        "torch is seeded with it at every episode's start, so every episode samples from one stream",
    )
    parser.add_argument("--pass-infos", action="store_true", help="act() gets each step's infos (module doc)")
    args = parser.parse_args()
    if args.pass_infos:
        pogema_toolbox.evaluator.run_episode = episode_with_infos  # what its sequential backend calls

    # what their eval.py registers
    ToolboxRegistry.register_env("Pogema-v0", create_env_base, EnvironmentBtlnck)
    ToolboxRegistry.register_algorithm(
        "AttnCoreMem", AttnCoreMemInference, AttnCoreMemInferenceConfig, follower_preprocessor
    )
    with open("env/test-bottlenecks-9-31000.yaml") as f:
        ToolboxRegistry.register_maps(yaml.safe_load(f))
    with open("experiments/sparse_rewards/sparse_rewards.yaml") as f:
        config = yaml.safe_load(f)

    grid = config["environment"]["grid_config"]
    known = set(grid["map_name"]["grid_search"])
    maps = [f"bottlenecks9-v_corr-{n}_len" for n in number_list(args.lengths)]
    missing = [m for m in maps if m not in known]
    if missing:
        raise SystemExit(f"eval_theirs.py: --lengths: not among their test maps: {', '.join(missing)}")
    grid["map_name"]["grid_search"] = maps
    grid["seed"]["grid_search"] = number_list(args.seeds)
    algo = {
        "name": "AttnCoreMem",
        "path_to_weights": os.path.abspath(args.run_dir),
        "checkpoint_type": "latest",
        "num_process": 1,
        "parallel_backend": "sequential",
        "device": "cpu",
        "seed": args.algo_seed,
    }
    if args.checkpoint:
        algo["custom_path_to_weights"] = os.path.abspath(args.checkpoint)
    config["algorithms"] = {args.name: algo}
    config["results_views"] = {}  # their plots need the full grid; the records are what is compared

    start = time.monotonic()
    results = evaluation(config)
    with open(os.path.join(args.run_dir, "config.json")) as f:
        train_seed = json.load(f)["seed"]
    # the whole test is srmt eval's bottleneck-test; a part of it is what srmt eval --lengths calls custom
    suite = "bottleneck-test" if set(maps) == known and grid["seed"]["grid_search"] == list(range(10)) else "custom"
    records = [as_our_record(r, args.name, suite, train_seed, args.checkpoint or args.run_dir) for r in results]
    opener = gzip.open if args.out.endswith(".gz") else open  # srmt report reads both
    with opener(args.out, "wt") as f:
        json.dump(records, f, indent=1)
    print(f"wrote {args.out}: {len(records)} episodes in {time.monotonic() - start:.0f} s")


def episode_with_infos(env, algo):
    """The toolbox's episode (reset with the config's seed, step until all agents are done or the time is
    up, its ResultsHolder's metrics) with the previous step's ``infos`` passed to ``act``."""
    algo.reset_states()
    holder = pogema_toolbox.evaluator.ResultsHolder()
    obs, _ = env.reset(seed=env.grid_config.seed)
    infos = None
    while True:
        actions = algo.act(obs, custom_num_agents=env.grid_config.num_agents, infos=infos)[0]
        obs, _, terminated, truncated, infos = env.step(actions)
        holder.after_step(infos)
        if all(terminated) or all(truncated):
            return holder.get_final()


def as_our_record(result: dict, name: str, suite: str, train_seed: int, checkpoint: str) -> dict:
    """Their toolbox's record of one episode with ``srmt eval``'s episode key (``bottleneck-L<L>``)."""
    grid = result["env_grid_search"]
    length = int(grid["map_name"].removeprefix("bottlenecks9-v_corr-").removesuffix("_len"))
    # their SoC is N x episode steps, what our records call SoC_ref; the wall time is no outcome
    names = {"SoC": "SoC_ref"}
    metrics = {names.get(k, k): v for k, v in result["metrics"].items() if k != "runtime"}
    return {
        "metrics": metrics,
        "env_grid_search": {"map_name": f"bottleneck-L{length}", "corridor_length": length, "seed": grid["seed"]},
        "algorithm": name,
        "suite": suite,
        "greedy": False,
        "backend": "authors-evaluation",
        "reward": "sparse",
        "train_seed": train_seed,
        "checkpoint": checkpoint,
    }


if __name__ == "__main__":
    main()
