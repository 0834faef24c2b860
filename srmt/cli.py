"""The ``srmt`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _bench(args: argparse.Namespace) -> int:
    from . import bench

    if args.what == "env":
        bench.run_env_bench(seconds=args.seconds, device=args.device, as_json=args.json)
    elif args.what == "models":
        bench.run_model_bench(seconds=args.seconds, device=args.device, as_json=args.json)
    return 0


def _models(args: argparse.Namespace) -> int:
    """Parameter counts of every core at both model sizes."""
    from .models import CORES, ActorCritic
    from .models.config import MODEL_SIZES, model_size
    from .models.policy import parameter_count

    print(f"{'core':<10}" + "".join(f"{size:>14}" for size in MODEL_SIZES))
    for core in CORES:
        counts = [parameter_count(ActorCritic(model_size(size, core=core))) for size in MODEL_SIZES]
        print(f"{core:<10}" + "".join(f"{c:>14,}" for c in counts))
    return 0


def _train(args: argparse.Namespace) -> int:
    import json

    from .checkpoint import list_checkpoints, load_checkpoint
    from .config import TrainConfig, config_from_args, preset
    from .ppo.trainer import train

    out = Path(args.out)
    if args.resume:
        found = list_checkpoints(out / "checkpoints")
        if not found:
            raise ValueError(f"resume: no checkpoint in {out / 'checkpoints'}")
        base = TrainConfig.from_dict(json.loads(load_checkpoint(found[-1])["config"]))
    else:
        base = preset(args.preset)
    cfg = config_from_args(base, args)
    print(f"srmt train: preset {args.preset if not args.resume else '(resumed)'}, core {cfg.model.core}, "
          f"reward {cfg.reward}, {cfg.total_steps:,} agent-steps -> {out}", file=sys.stderr)  # fmt: skip
    last = train(cfg, out, resume=args.resume)
    keys = ("agent_steps", "charts/sps", "charts/CSR", "charts/ISR", "charts/reward")
    print(json.dumps({k: last[k] for k in keys if k in last}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="srmt", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks: agent-steps per second")
    bench.add_argument("what", choices=["env", "models"], help="what to benchmark")
    bench.add_argument("--seconds", type=float, default=3.0, help="measuring time per configuration and side")
    bench.add_argument("--device", default="cpu", help="torch device for our side")
    bench.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    bench.set_defaults(func=_bench)
    from .config import PRESETS, add_config_flags

    train = sub.add_parser(
        "train",
        help="train a policy with PPO",
        description="Train with PPO. Every field of the config is a flag; the preset gives the defaults.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    train.add_argument("--preset", default="bottleneck-sparse", choices=list(PRESETS), metavar="NAME",
                       help=f"named starting config: {', '.join(PRESETS)}")  # fmt: skip
    train.add_argument("--out", default="runs/default", help="run folder: config, logs, checkpoints")
    train.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    add_config_flags(train)
    train.set_defaults(func=_train)
    models = sub.add_parser("models", help="parameter counts of every core at both model sizes")
    models.set_defaults(func=_models)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, FileNotFoundError, RuntimeError) as err:
        print(f"srmt: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
