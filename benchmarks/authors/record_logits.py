"""Records what the authors' own inference (their ``srmt/inference.py``, ``AttnCoreMemInference``) computes on
a few Bottleneck episodes, for ``srmt import-authors``'s test: their preprocessed observations, the agents'
activity, their action logits and the actions they sampled, step by step with memory carried, and the
checkpoint's weights (the position table cut to the positions used). Run it from their checkout with
their virtual environment (``setup.sh``):

    cd $AUTHORS/srmt && $AUTHORS/venv/bin/python /path/to/benchmarks/authors/record_logits.py \\
        RUN_DIR CHECKPOINT.pth OUT.npz [--maps NAME,NAME,...] [--seed 0]

RUN_DIR is their run folder (its ``config.json``). Only their code computes; this script stores arrays.
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compat  # noqa: E402,F401  (their code on torch 2.13 without CUDA)

sys.path.insert(0, os.getcwd())  # their checkout

import numpy as np  # noqa: E402
import torch  # noqa: E402
from env.create_env import create_env_base  # noqa: E402  (theirs)
from srmt.inference import AttnCoreMemInference, AttnCoreMemInferenceConfig  # noqa: E402  (theirs)
from srmt.preprocessing import follower_preprocessor  # noqa: E402  (theirs)
from srmt.training_config import EnvironmentBtlnck  # noqa: E402  (theirs)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run_dir")
    parser.add_argument("checkpoint")
    parser.add_argument("out")
    parser.add_argument("--maps", default=",".join(f"bottlenecks9-v_corr-{n}_len" for n in (3, 5, 20)))
    parser.add_argument("--seed", type=int, default=0, help="the first episode's seed; the next ones count up")
    parser.add_argument("--steps", type=int, default=48, help="steps recorded per episode")
    args = parser.parse_args()

    cfg = AttnCoreMemInferenceConfig(path_to_weights=args.run_dir, custom_path_to_weights=args.checkpoint, device="cpu")
    algo = AttnCoreMemInference(cfg)
    maps = args.maps.split(",")
    record = {}
    for e, name in enumerate(maps):
        env_cfg = EnvironmentBtlnck(with_animation=False)
        env_cfg.grid_config.map_name = name
        seed = args.seed + e  # another instance (and sampling stream) per episode
        env_cfg.grid_config.seed = seed
        env = follower_preprocessor(create_env_base(env_cfg), cfg)
        torch.manual_seed(seed)
        algo.reset_states()  # (seeds torch with their config's seed: reseeded below)
        torch.manual_seed(seed)
        obs, _ = env.reset(seed=seed)
        infos = None
        steps = {"obs": [], "active": [], "logits": [], "actions": []}
        for _ in range(args.steps):
            active = [True] * len(obs) if infos is None else [bool(i["is_active"]) for i in infos]
            actions, out = algo.act(obs, infos=infos)
            steps["obs"].append(np.stack([o["obs"] for o in obs]))
            steps["active"].append(np.array(active))
            steps["logits"].append(out["action_logits"])
            steps["actions"].append(np.asarray(actions))
            obs, _, terminated, truncated, infos = env.step(actions)
            if all(terminated) or all(truncated):
                break
        for key, values in steps.items():
            record[f"episode{e}/{key}"] = np.stack(values)
    state = algo.net.state_dict()
    used = 2 + algo.cfg.rollout  # memory token, history, current token
    for key, value in state.items():
        value = value.cpu().numpy()
        record[f"weights/{key}"] = value[:used] if key.endswith("wpe.weight") else value
    with open(os.path.join(args.run_dir, "config.json")) as f:
        record["config"] = np.array(json.dumps(json.load(f)))
    record["maps"] = np.array(maps)  # episode e: maps[e] with seed args.seed + e
    record["seeds"] = args.seed + np.arange(len(maps))
    np.savez_compressed(args.out, **record)
    print(f"wrote {args.out}: {len(maps)} episodes of up to {args.steps} steps")


if __name__ == "__main__":
    main()
