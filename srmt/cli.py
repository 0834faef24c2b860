"""The ``srmt`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .eval.baselines import SCRIPTED_NAMES
from .parsing import count, parse_list


def _bench(args: argparse.Namespace) -> int:
    if args.load < 0:
        raise ValueError(f"load: expected 0 or more busy processes, got {args.load}")
    kwargs = dict(seconds=args.seconds, as_json=args.json, load=args.load)
    alone = ("env", "planner", "torchrl", "expert")  # no policy in these
    if args.what in alone and args.cores is not None:
        raise ValueError(f"cores: bench {args.what} measures no policy; --cores is for bench models and train")
    if args.preset is not None and args.what != "train":
        raise ValueError(f"preset: bench {args.what} has fixed configurations; --preset is for bench train")
    if args.what not in alone:
        kwargs["cores"] = _cores(args.cores)
    if args.what == "train":
        kwargs["threads"] = args.threads
        if args.preset is not None:
            from .config import preset

            preset(args.preset)  # an unknown name: the one-line error before any work
            kwargs["preset_name"] = args.preset
    from . import bench  # torch: after the checks above, which then answer at once
    from .loop import resolve_device
    from .threads import busy_load, set_threads

    kwargs["device"] = str(resolve_device(args.device))  # cuda on a CPU build: a clear error before any work
    run = {"env": bench.run_env_bench, "models": bench.run_model_bench, "train": bench.run_train_bench,
           "planner": bench.run_planner_bench, "torchrl": bench.run_torchrl_bench,
           "expert": bench.run_expert_bench}[args.what]  # fmt: skip
    with busy_load(args.load):
        set_threads(args.threads)  # after the load started, so an adaptive count sees it
        run(**kwargs)
    return 0


def _cores(text: str | None) -> tuple[str, ...]:
    from .models.config import CORE_NAMES

    return tuple(parse_list(text, "cores", valid=CORE_NAMES)) if text is not None else CORE_NAMES


def _export(args: argparse.Namespace) -> int:
    from .checkpoint import load_checkpoint
    from .integrations.onnx_export import check_export, export_policy
    from .tasks import MAP_SETS, train_map_cases
    from .training import policy_from_checkpoint

    if not args.out.endswith(".onnx"):
        raise ValueError(f"out: {args.out} must end in .onnx")
    if args.check_episodes < 0:
        raise ValueError(f"check-episodes: expected 0 or more, got {args.check_episodes}")
    check_writable(Path(args.out), "out", is_dir=False)
    policy, cfg = policy_from_checkpoint(load_checkpoint(args.checkpoint))
    if cfg.algo not in ("ppo", "imitation"):
        raise ValueError(f"checkpoint: srmt export writes actor-critic policies (PPO or imitation, any core), "
                         f"not {cfg.algo}")  # fmt: skip
    path = export_policy(policy, cfg, args.out)
    print(f"wrote {path}")
    if args.check_episodes:
        suite = {"bottleneck": "bottleneck-test", "crowd": "crowd-test"}.get(cfg.task, cfg.task)
        cases = MAP_SETS[suite].cases()[: args.check_episodes] if suite in MAP_SETS else train_map_cases(
            cfg.task, 1, cfg.episode_steps)[: args.check_episodes]  # fmt: skip
        worst, relative = check_export(policy, path, cases)
        print(f"onnxruntime vs PyTorch over {len(cases)} whole episodes: largest difference {worst:.2e} "
              f"({relative:.2e} relative to the output's size)")  # fmt: skip
        if relative > 1e-5:
            raise ValueError(f"export: onnxruntime differs from PyTorch by {relative:.2e} (relative)")
    return 0


def _import_follower_lite(args: argparse.Namespace) -> int:
    from .follower_lite import import_follower_lite

    if not Path(args.onnx).is_file():
        raise ValueError(f"onnx: no file {args.onnx}")
    check_writable(Path(args.out), "out", is_dir=False)
    print(f"wrote {import_follower_lite(args.onnx, args.out)}")
    return 0


def _import_authors(args: argparse.Namespace) -> int:
    from .authors_import import import_authors

    check_writable(Path(args.out), "out", is_dir=False)
    print(f"wrote {import_authors(args.checkpoint, args.out, args.config)}")
    return 0


def _models(args: argparse.Namespace) -> int:
    """Parameter counts of every core at every model size (a size that is one published network: its core only)."""
    from .models import CORES, ActorCritic
    from .models.config import MODEL_SIZES, SIZE_CORES, model_size
    from .models.policy import parameter_count

    print(f"{'core':<10}" + "".join(f"{size:>18}" for size in MODEL_SIZES))
    for core in CORES:
        counts = [f"{parameter_count(ActorCritic(model_size(size, core=core))):,}"
                  if core in SIZE_CORES.get(size, (core,)) else "-" for size in MODEL_SIZES]  # fmt: skip
        print(f"{core:<10}" + "".join(f"{c:>18}" for c in counts))
    return 0


def _train(args: argparse.Namespace) -> int:
    import json

    from .checkpoint import load_newest_good
    from .config import TrainConfig, config_from_args, preset
    from .training import train

    out = Path(args.out)
    if args.resume and args.force:
        raise ValueError("train: --resume continues the run in --out and --force replaces it; give one of them")
    from .runfolder import check_run_folder

    saved = None
    if args.resume:
        check_run_folder(out, resume=True, force=False)
        saved = load_newest_good(out / "checkpoints")
        base = TrainConfig.from_dict(json.loads(saved["config"]))
    else:
        base = preset(args.preset)
    cfg = config_from_args(base, args)
    cfg.validate()
    if args.print_config:
        print(cfg.to_json())
        return 0
    done = saved is not None and finished_run(saved, cfg)
    if done:  # nothing to train: say so, and leave the run folder (logs included) as it is
        print(f"srmt train: the run in {out} is finished ({done}); nothing to do. Give --total-steps "
              "above that to train it further.", file=sys.stderr)  # fmt: skip
        return 0
    check_writable(out, "out")
    if not args.resume:  # a resumed folder was checked before its checkpoint was read
        check_run_folder(out, resume=False, force=args.force)
    from .distributed import from_environment

    main_process = from_environment().main
    if main_process:
        core = f"core {cfg.model.core}"
        method = {"ppo": core, "imitation": f"imitation, {core}"}.get(cfg.algo, cfg.algo)
        print(f"srmt train: preset {args.preset if not args.resume else '(resumed)'}, {method}, "
              f"reward {cfg.reward}, {cfg.total_steps:,} agent-steps -> {out}", file=sys.stderr)  # fmt: skip
    last = train(cfg, out, resume=args.resume, force=args.force)
    keys = ("agent_steps", "charts/sps", "charts/CSR", "charts/ISR", "charts/reward", "stopped_early")
    if main_process:
        print(json.dumps({k: last[k] for k in keys if k in last}))
    return 0


def finished_run(checkpoint: dict, cfg) -> str:
    """Why the run of its newest ``checkpoint`` is finished under ``cfg``, or "" while it has work left."""
    steps = int(checkpoint.get("agent_steps", 0))
    if steps >= cfg.total_steps:
        return f"{steps:,} of {cfg.total_steps:,} agent-steps"
    streak = int(checkpoint.get("solved_streak", 0))
    if cfg.stop_when_solved and streak >= cfg.stop_when_solved:
        return f"stopped early at {steps:,} agent-steps: training-map CSR 1.0 in {streak} evaluations in a row"
    return ""


def check_writable(path: Path, what: str, is_dir: bool = True) -> None:
    """Fails before any work starts when ``path`` (a folder, or a file's folder) cannot be written."""
    import os

    folder = path if is_dir else path.parent
    probe = folder
    while not probe.exists():  # the nearest existing ancestor must let us create the rest
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{what}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{what}: {folder} is not writable")
    if not is_dir and path.is_dir():
        raise ValueError(f"{what}: {path} is a folder, expected a file name")
    if not is_dir and path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{what}: {path} is not writable")


def _eval(args: argparse.Namespace) -> int:
    import dataclasses
    import functools
    import time

    from . import distributed
    from .checkpoint import load_checkpoint
    from .eval.play import record_fields, run_suite
    from .eval.results import case_records, write_results
    from .eval.suites import narrow_cases, parse_indices, parse_lengths, suite_cases
    from .loop import resolve_device
    from .models.policy import ActorCritic
    from .progress import progress_bar
    from .tasks import check_observation, check_policy_fits, suite_name
    from .training import policy_from_checkpoint

    if args.lengths and args.suite:
        raise ValueError("lengths: give --lengths (custom corridors) or --suite NAME, not both")
    lengths = parse_lengths(args.lengths) if args.lengths else None
    suite = "custom" if lengths else suite_name(args.suite or "bottleneck-test")  # benchmark names are aliases
    cases = suite_cases(suite, lengths)
    agents = parse_list(args.agents, "agents", int) if args.agents else None
    cases = narrow_cases(cases, agents, parse_indices(args.maps, "maps") if args.maps else None)
    if not args.checkpoint and not args.scripted:
        raise ValueError("eval: give --checkpoint RUN (one or more) or --scripted NAME")
    if args.backend == "pogema" and args.scripted:
        raise ValueError("backend: scripted baselines run on the srmt backend only")
    if args.shield and (args.backend == "pogema" or not args.checkpoint):
        raise ValueError("shield: shields the --checkpoint policies, on the srmt backend")
    check_writable(Path(args.out), "out", is_dir=False)  # before the episodes, not after
    from .threads import set_threads

    # Beside another busy process torch's one-thread-per-core default spins: 30 episodes took 2.5 s with
    # it and 0.2 s with one thread beside a training run on 2 cores (measured); adapting avoids that.
    set_threads(args.threads)
    ctx = distributed.from_environment()  # under torchrun the cases are split between the processes
    device = resolve_device(args.device, ctx.local_rank)
    distributed.init(ctx, device)
    # Every checkpoint is read and checked against the suite before the first episode.
    jobs = []
    for what in args.checkpoint or []:
        data = load_checkpoint(what, device)
        policy, cfg = policy_from_checkpoint(data, device)
        observation = args.observation or cfg.model.observation
        if args.observation:  # another observation (another planner setting, say): the network must fit it
            for task in sorted({c.task for c in cases}):
                try:
                    check_observation(task, dataclasses.replace(cfg.model, observation=args.observation))
                except ValueError as err:
                    raise ValueError(f"observation: checkpoint {data['path']} cannot see it: {err}") from None
        check_policy_fits(cfg.task, cfg.model.obs_radius, [c.task for c in cases], f"checkpoint {data['path']}",
                          observation)  # fmt: skip
        if args.shield and not isinstance(policy, ActorCritic):
            raise ValueError(f"shield: checkpoint {data['path']} is not an actor-critic policy (PPO, imitation)")
        jobs.append((what, dict(policy=policy, cfg=cfg, checkpoint=data["path"], observation=observation,
                                algorithm=args.algorithm, shield=args.shield)))  # fmt: skip
    jobs += [(what, dict(scripted=what)) for what in args.scripted or []]
    records: list[dict] = []
    common = dict(suite=suite, greedy=args.greedy, backend=args.backend)

    # The finished episodes of the job that runs (index -> metrics), kept with the finished jobs' records
    # if the evaluation is interrupted.
    done: dict[int, dict] = {}
    job: dict = {}
    try:
        for what, job in jobs:
            described = {k: v for k, v in job.items() if k != "policy"}
            name, _ = record_fields(**common, **described)
            start = time.perf_counter()
            done = {}
            total = len(cases[ctx.rank :: ctx.world])
            with progress_bar(total, f"{name} {Path(what).name}", disable=not ctx.main) as bar:
                played, results = run_suite(
                    cases, **common, **job, torch_seed=args.torch_seed, device=device, progress=bar,
                    finished=None if ctx.active else done.__setitem__,
                    map_cases=functools.partial(distributed.map_sharded, ctx=ctx),
                )  # fmt: skip
            records += played
            done = {}
            took = time.perf_counter() - start
            shown = [k for k in ("CSR", "ISR", "avg_throughput") if all(k in r for r in results)]
            means = "  ".join(f"{k} {sum(r[k] for r in results) / len(results):.3f}" for k in shown)
            if ctx.main:
                print(f"{name:<14} {what}: {len(cases)} episodes in {took:.1f} s  {means}", file=sys.stderr)
    except KeyboardInterrupt:
        ids = sorted(done)
        name, fields = record_fields(**common, **{k: v for k, v in job.items() if k != "policy"})  # the job cut short
        partial = records + case_records([cases[i] for i in ids], [done[i] for i in ids], algorithm=name, **fields)
        if partial and ctx.main:
            out = Path(args.out)  # r.json or r.json.gz -> r.partial.json
            kept = out.with_name(out.name.removesuffix(".gz").removesuffix(".json") + ".partial.json")
            write_results(partial, kept)
            print(f"srmt: interrupted; the {len(partial)} finished episodes are in {kept} ({args.out} is "
                  "untouched)", file=sys.stderr)  # fmt: skip
        raise
    if not ctx.main:  # rank 0 writes the one records file
        return 0
    json_path, csv_path = write_results(records, args.out)
    print(f"wrote {json_path} and {csv_path}", file=sys.stderr)
    return 0


def _report(args: argparse.Namespace) -> int:
    from .eval.results import markdown_report

    compare = tuple(parse_list(args.compare, "compare")) if args.compare is not None else None
    if compare is not None and len(compare) != 2:
        raise ValueError(f"compare: expected two method names like SRMT,RMT, got {args.compare!r}")
    if args.out:
        check_writable(Path(args.out), "out", is_dir=False)
    metrics = ",".join(parse_list(args.metric, "metric"))
    text = markdown_report(_records(args), compare, metrics)
    if args.out:
        Path(args.out).write_text(text)
    print(text)
    return 0


def _plot(args: argparse.Namespace) -> int:
    from .eval.plots import bars_by_reward, generalisation

    check_writable(Path(args.out), "out")
    records = _records(args)
    for path in bars_by_reward(records, args.out) + generalisation(records, args.out):
        print(path)
    return 0


def _curves(args: argparse.Namespace) -> int:
    import json

    from .eval.plots import learning_curves

    check_writable(Path(args.out), "out")
    summaries = []
    for name in args.summaries:
        try:
            summary = json.loads(Path(name).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"summaries: cannot read {name}: {e}") from None
        if not isinstance(summary, dict) or "reward" not in summary or "algorithm" not in summary:
            raise ValueError(f"summaries: {name} is not a sweep run summary (summary/<run>.json)")
        if not args.regime or summary.get("regime") == args.regime:
            summaries.append(summary)
    if args.regime and not summaries:
        raise ValueError(f"regime: no summary of regime {args.regime!r} among the {len(args.summaries)} given")
    # Runs that cannot be drawn are named, not dropped in silence.
    no_curve = [s.get("name", s["algorithm"]) for s in summaries if not s.get("train_map_curve")]
    no_metric = [
        s.get("name", s["algorithm"])
        for s in summaries
        if s.get("train_map_curve") and not s["train_map_curve"].get(args.metric)
    ]
    if no_curve:
        print(f"srmt curves: left out {len(no_curve)} of {len(summaries)} runs whose summary holds no curve (summaries "
              f"written before sweeps kept one, or runs that never evaluated): {', '.join(no_curve)}",
              file=sys.stderr)  # fmt: skip
    if no_metric:
        print(f"srmt curves: left out {len(no_metric)} of {len(summaries)} runs whose curve has no {args.metric} "
              f"(not logged by that run): {', '.join(no_metric)}", file=sys.stderr)  # fmt: skip
    for path in learning_curves(summaries, args.out, args.metric):
        print(path)
    return 0


def _records(args: argparse.Namespace) -> list[dict]:
    """The records of ``args.results``, kept to ``--reward``/``--regime`` when given."""
    from .eval.results import read_results

    records = read_results(args.results)
    for field in ("reward", "regime"):
        wanted = getattr(args, field, None)
        if wanted:
            kept = [r for r in records if str(r.get(field, "")) in (wanted, "")]  # scripted floors have none
            if not any(r.get(field) == wanted for r in kept):
                found = sorted({str(r.get(field)) for r in records if r.get(field)})
                raise ValueError(f"{field}: no records with {field} {wanted!r}; found {', '.join(found) or 'none'}")
            records = kept
    return records


def _policy_of(checkpoint: str):
    from .checkpoint import load_checkpoint
    from .training import policy_from_checkpoint

    return policy_from_checkpoint(load_checkpoint(checkpoint))


def _render(args: argparse.Namespace) -> int:
    from .progress import progress_bar
    from .tasks import suite_name
    from .viz.render import render_episode, write_episode

    if bool(args.checkpoint) == bool(args.scripted):
        raise ValueError("render: give exactly one of --checkpoint RUN or --scripted NAME")
    if args.shield and not args.checkpoint:
        raise ValueError("shield: shields a --checkpoint policy")
    if Path(args.out).suffix not in (".svg", ".gif"):
        raise ValueError(f"out: {args.out} must end in .svg or .gif")
    check_writable(Path(args.out), "out", is_dir=False)
    from .tasks import MAP_SETS, check_policy_fits
    from .threads import set_threads

    # As in eval: beside a busy process torch's thread per core spins (24 steps of 64 agents on a maze took
    # 32.9 s with 2 threads and 9.1 s with 1, beside three trainings on 2 cores; measured).
    set_threads(args.threads)

    map_text = _read_map(args.map) if args.map else None
    suite = suite_name(args.suite) if args.suite else None
    policy, name = None, args.scripted
    if args.checkpoint:
        from .training import method_name

        policy, cfg = _policy_of(args.checkpoint)
        task = MAP_SETS[suite].task if suite else ("crowd" if args.agents > 2 else "bottleneck")  # a --map too
        check_policy_fits(
            cfg.task, cfg.model.obs_radius, [task], f"checkpoint {args.checkpoint}", cfg.model.observation
        )
        name = method_name(cfg) + ("+CS-PIBT" if args.shield else "")
    with progress_bar(0, "render", unit="step") as bar:
        ep = render_episode(policy=policy, scripted=args.scripted, length=args.length, seed=args.seed,
                            map_text=map_text, max_steps=args.steps, greedy=args.greedy, progress=bar,
                            agents=args.agents, suite=suite, shield=args.shield)  # fmt: skip
    task = f"crowd N={args.agents}" if args.agents > 2 else "bottleneck"
    where = args.map or f"{task} L={args.length} seed={args.seed}"
    if args.suite:
        where = f"{args.suite} seed {args.seed}, {args.agents} agents"
    path = write_episode(ep, args.out, title=f"{name} on {where}")
    m = ep.metrics
    if "avg_throughput" in m:
        print(f"{path}: {ep.frames - 1} steps, throughput {m['avg_throughput']:.3f} goals per step")
    else:
        csr, isr = m.get("CSR", float("nan")), m.get("ISR", float("nan"))
        print(f"{path}: {ep.frames - 1} steps, CSR {csr:.0f}, ISR {isr:.2f}")
    return 0


MAX_MEMORY_SEEDS = 1000  # analyze-memory holds every pair's distances of every step in memory


def _read_map(path: str) -> str:
    """A POGEMA ASCII map file's text, with a one-line error naming the file."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"map: {path} does not exist") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"map: {path} is not a text map (byte {err.object[err.start]:#04x} at offset {err.start} "
                         "is not UTF-8); maps use . # and letters") from None  # fmt: skip
    except IsADirectoryError:
        raise ValueError(f"map: {path} is a folder, expected a map file") from None


def _analyze_memory(args: argparse.Namespace) -> int:
    from .eval.suites import parse_lengths
    from .progress import progress_bar
    from .tasks.crowd import check_crowd
    from .viz.memory import analyze_memory

    lengths = parse_lengths(args.lengths)
    if not 1 <= args.seeds <= MAX_MEMORY_SEEDS:  # every agent pair's memories of every step are kept
        raise ValueError(f"seeds: from 1 to {MAX_MEMORY_SEEDS:,} per length, got {args.seeds:,}")
    check_crowd(lengths[0], args.agents)  # before the policy loads, not inside the first episode
    check_writable(Path(args.out), "out")
    policy, cfg = _policy_of(args.checkpoint)
    from .tasks import check_policy_fits

    task = "crowd" if args.agents > 2 else "bottleneck"
    check_policy_fits(cfg.task, cfg.model.obs_radius, [task], f"checkpoint {args.checkpoint}", cfg.model.observation)
    with progress_bar(len(lengths) * args.seeds, "analyze-memory") as bar:
        summary = analyze_memory(policy, args.out, lengths=lengths, seeds=range(args.seeds), agents=args.agents,
                                 title=cfg.model.core.upper(), progress=bar)  # fmt: skip
    if "same_room_mean" in summary:
        print(f"same-room pairs: mean memory distance {summary['same_room_mean']:.3f} vs {summary['other_mean']:.3f} "
              f"for the others (Mann-Whitney p = {summary['mannwhitney_p']:.2g})")  # fmt: skip
    print(
        f"{summary['steps']} agent-pair steps: Pearson r = {summary['pearson_r']:.3f} "
        f"(p = {summary['pearson_p']:.2g}), "
        f"Spearman rho = {summary['spearman_rho']:.3f} (p = {summary['spearman_p']:.2g}); plot in {args.out}"
    )
    return 0


def _quickstart(args: argparse.Namespace) -> int:
    import time

    check_writable(Path(args.out), "out")
    start = time.perf_counter()
    cores = _cores(args.cores)  # before the imports of torch below: an unknown core answers at once
    from .eval.suites import parse_lengths
    from .quickstart import quickstart
    from .tasks import QUICK_LENGTHS

    lengths = tuple(parse_lengths(args.lengths)) if args.lengths else QUICK_LENGTHS
    table = quickstart(args.out, steps=args.steps, cores=cores, lengths=lengths,
                       seed=args.seed, eval_every=args.eval_every)  # fmt: skip
    print(table)
    print(f"quickstart: done in {time.perf_counter() - start:.0f} s; everything is in {args.out}/", file=sys.stderr)
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from .config import ALGOS, REWARD_NAMES
    from .progress import duration
    from .sweep import (
        REGIMES,
        check_prerequisites,
        estimate,
        finished,
        finished_speeds,
        grid,
        regime_config,
        run_sweep,
        ship_best,
        write_progress,
    )

    algos = parse_list(args.algos, "algos", valid=ALGOS[:3])  # imitation: its own regimes, not --algos
    ppo_cores = _cores(args.cores)  # checked even when no PPO run uses them: a typo should not pass unseen
    cores = (list(ppo_cores) if "ppo" in algos else []) + [a for a in ALGOS[1:] if a in algos]
    rewards = parse_list(args.rewards, "rewards", valid=(*REWARD_NAMES, "follower"))  # follower: lifelong's
    seeds = parse_list(args.seeds, "seeds", int)
    regimes = parse_list(args.regimes, "regimes", valid=REGIMES)
    if args.jobs < 1:
        raise ValueError(f"jobs: must be at least 1, got {args.jobs}")
    if args.threads is not None and args.threads < 0:
        raise ValueError(f"threads: expected 0 (adapt to the load) or a positive count, got {args.threads}")
    total = args.total_steps
    if total is not None and total < 1:
        raise ValueError(f"total-steps: must be at least 1, got {total}")
    specs = grid(cores, rewards, seeds, regimes)
    for spec in specs:
        regime_config(spec, total).validate()
    out, work = Path(args.out), Path(args.work or Path("runs") / "sweeps" / Path(args.out).name)
    if not args.park_every >= 0:
        raise ValueError(f"park-every: must be 0 (never) or more seconds, got {args.park_every}")
    check_prerequisites(specs, out, ordered=args.executor == "local")  # dask starts runs in no order

    def tell_duration(runs) -> None:
        # A configuration with finished runs in --out keeps their speed; the others are measured, which
        # takes a few seconds each (minutes for imitation): say so first, so the wait is not silent.
        known = finished_speeds(out, specs)
        kinds = {(s.regime, s.core): regime_config(s, total).algo for s in runs if (s.regime, s.core) not in known}
        if kinds:
            rounds = sum(algo == "imitation" for algo in kinds.values())
            more = f", and a minute or two for each of its {rounds} imitation configuration(s)" if rounds else ""
            print(f"measuring the training speed of {len(kinds)} configuration(s), about "
                  f"{4 * (len(kinds) - rounds)} s{more} ...", flush=True)  # fmt: skip
        est = estimate(runs, args.jobs, total, known=known)
        from_runs = {f"{regime}/{core}" for regime, core in known}
        speeds = ", ".join(f"{k} {v:,}/s" + (" (its finished runs)" if k in from_runs else "")
                           for k, v in est["speeds"].items())  # fmt: skip
        budgets = sorted({regime_config(s, total).total_steps for s in runs})  # regimes have their own
        steps = f"{budgets[0]:,}" if len(budgets) == 1 else f"{budgets[0]:,} to {budgets[-1]:,}"
        print(f"{len(runs)} runs of up to {steps} agent-steps, {args.jobs} at a time; training speeds: {speeds}")
        print(
            f"estimated total: {duration(est['hours'] * 3600)} if no run stops early (the early-stopping rule "
            "shortens it); Ctrl-C stops every run with a checkpoint, the same command continues",
            flush=True,
        )

    if args.executor != "local":
        from .integrations.dask_sweep import scheduler_address

        scheduler_address(args.executor)  # a malformed address fails here, before the speed measurement
    if args.dry_run:
        for i, spec in enumerate(specs, 1):
            print(f"{i:>3}  {spec.name}", flush=True)
        tell_duration(specs)
        return 0
    check_writable(out, "out")
    check_writable(work, "work")
    todo = [s for s in specs if finished(out, s) is None]
    if todo and args.executor == "local":  # the estimate measures this machine's speed
        tell_duration(todo)
    write_progress(out, specs, work=work)
    if args.executor == "local":
        failed = run_sweep(specs, out, work, args.jobs, total, args.park_every, args.threads)
    else:
        from .integrations.dask_sweep import run_sweep_on_dask

        failed = run_sweep_on_dask(specs, out, work, args.executor, total, args.park_every, args.threads or 1)
    if args.ship and failed == 0:
        for path in ship_best(specs, out, work, Path(args.ship)):
            print(f"shipped {path}", file=sys.stderr)
    if failed < 0:
        return 128 - failed
    print(f"srmt sweep: done; {failed} failed; progress in {out / 'progress.md'}", file=sys.stderr)
    return 1 if failed else 0


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's one-line errors (``srmt: error: ...``) instead of usage and message."""

    def error(self, message: str):
        self.exit(2, f"srmt: error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from .tasks import SUITE_ALIASES

    parser = _Parser(prog="srmt", description=__doc__)
    parser.add_argument("--version", action="version", version=f"srmt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks: agent-steps per second")
    bench.add_argument(
        "what",
        choices=["env", "models", "train", "planner", "torchrl", "expert"],
        help="what to benchmark (expert: PIBT's labels per second)",
    )
    bench.add_argument("--seconds", type=float, default=3.0, help="measuring time per configuration and side")
    bench.add_argument("--device", default="cpu", help="torch device for our side")
    bench.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    bench.add_argument("--load", type=int, default=0, help="busy-loop processes competing for the CPU meanwhile")
    bench.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: adapt to the load)")
    bench.add_argument("--cores", help="models and train: cores to measure, comma-separated (default: all)")
    bench.add_argument("--preset", help="train: the preset to train (default bottleneck-sparse), e.g. "
                       "imitation-lifelong-mazes")  # fmt: skip
    bench.set_defaults(func=_bench)
    from .config import PRESETS, add_config_flags

    train = sub.add_parser(
        "train",
        help="train a policy (PPO with any core, QPLEX or MAMBA: --algo)",
        description="Train a policy with PPO (any core), QPLEX or MAMBA (--algo). Every field of the config is a "
        "flag; the preset gives the defaults "
        "(see them with --preset NAME --print-config).",
    )
    train.add_argument("--preset", default="bottleneck-sparse", choices=list(PRESETS), metavar="NAME",
                       help=f"named starting config: {', '.join(PRESETS)}")  # fmt: skip
    train.add_argument("--out", default="runs/default", help="run folder: config, logs, checkpoints")
    train.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    train.add_argument("--force", action="store_true", help="replace whatever run --out already holds")
    train.add_argument("--print-config", action="store_true", help="print the resolved config (preset + flags), exit")
    add_config_flags(train)
    train.set_defaults(func=_train)
    ev = sub.add_parser("eval", help="evaluate checkpoints (and scripted baselines) on a test suite")
    ev.add_argument("--checkpoint", nargs="+", help="run folders or checkpoint files (several: seeds, methods)")
    ev.add_argument(
        "--scripted",
        nargs="+",
        choices=list(SCRIPTED_NAMES),
        help="scripted baselines (pibt: the centralised planner PIBT, see srmt/scripted.py; pibt-ordered: its ties "
        "by the move order, not drawn; pibt-follower: each agent tries its Follower planner's waypoint first)",
    )
    ev.add_argument("--suite", help="bottleneck-test (the default) | bottleneck-train | bottleneck-quick | "
                    "bottleneck-shapes (unseen geometries, docs/shapes.png) | "
                    "crowd-test | crowd-train | lifelong-mazes | lifelong-random | lifelong-warehouse (or the "
                    "benchmark's names validation-mazes, validation-random, wfi_warehouse) | lifelong-mazes-train | "
                    "lifelong-random-train (the first 128 training maps, maps 128-255, to tune on)")  # fmt: skip
    ev.add_argument("--lengths", help="custom corridor lengths instead of a suite, e.g. 5,100,1000 (test seeds 0-9, "
                    "limit 2L+100)")  # fmt: skip
    ev.add_argument("--agents", help="only the episodes with these numbers of agents, e.g. 64 or 8,16")
    ev.add_argument("--maps", help="only these maps, e.g. 0-15 or 3,7 (lifelong: the validation map, warehouse: the "
                    "instance; Bottleneck: the test seed)")  # fmt: skip
    ev.add_argument("--greedy", action="store_true", help="most likely actions instead of sampling")
    ev.add_argument("--shield", choices=["pibt"], help="carry the policies' choices out through CS-PIBT: PIBT takes "
                    "each agent's ranking of its moves instead of its distances (a collision shield, not "
                    "decentralised; records named CORE+CS-PIBT)")  # fmt: skip
    ev.add_argument("--observation", help="what the policies see instead of what they were trained on, e.g. "
                    "follower-plain (Follower's planner without congestion costs) for a follower policy")  # fmt: skip
    ev.add_argument("--torch-seed", type=int, default=0, help="seed of the per-episode sampling streams")
    ev.add_argument("--backend", choices=["srmt", "pogema"], default="srmt", help="engine that runs the episodes")
    ev.add_argument("--algorithm", help="name for the records (default: the core's name)")
    ev.add_argument("--device", default="cpu")
    ev.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: adapt to the load)")
    ev.add_argument("--out", default="results.json", help="records (JSON list) and a CSV beside it; Ctrl-C keeps the "
                    "finished episodes in OUT's .partial.json")  # fmt: skip
    ev.set_defaults(func=_eval)
    rep = sub.add_parser("report", help="Markdown table with 95%% intervals, and a Wilcoxon test")
    rep.add_argument("results", nargs="+")
    rep.add_argument("--compare", help="two methods to test, e.g. SRMT,RMT; SRMT,all: SRMT against every other method")
    rep.add_argument("--metric", default="CSR", help="metric(s) of the paired tests, e.g. CSR,SoC")
    rep.add_argument("--out", help="also write the Markdown here")
    rep.add_argument("--reward", help="only the records of this training reward (and the scripted floors)")
    rep.add_argument("--regime", help="only the records of this sweep regime (ours, paper)")
    rep.set_defaults(func=_report)
    plot = sub.add_parser("plot", help="the paper's figures 2 and 3 as PNG and SVG")
    plot.add_argument("results", nargs="+")
    plot.add_argument("--out", default="figures", help="folder for the figures")
    plot.add_argument("--reward", help="only the records of this training reward (and the scripted floors)")
    plot.add_argument("--regime", help="only the records of this sweep regime (ours, paper)")
    curves = sub.add_parser("curves", help="learning curves (training-map evaluations) from sweep summaries")
    curves.add_argument("summaries", nargs="+", help="a sweep's summary/<run>.json files")
    curves.add_argument("--out", default="figures", help="folder for the figure")
    curves.add_argument("--metric", default="CSR", choices=["CSR", "ISR", "throughput", "entropy", "lr"],
                        help="CSR, ISR, throughput (lifelong runs): training-map evaluations; entropy, lr: from "
                        "training")  # fmt: skip
    plot.set_defaults(func=_plot)
    curves.add_argument("--regime", help="only the runs of this sweep regime (ours, paper, crowd)")
    curves.set_defaults(func=_curves)
    ren = sub.add_parser("render", help="an animated episode as SVG or GIF")
    ren.add_argument("--checkpoint", help="run folder or checkpoint file")
    ren.add_argument("--scripted", choices=list(SCRIPTED_NAMES), help="a scripted baseline instead")
    ren.add_argument("--length", type=int, default=30, help="Bottleneck corridor length")
    ren.add_argument("--seed", type=int, default=0, help="Bottleneck test seed (instance)")
    ren.add_argument("--map", help="a POGEMA ASCII map file with agents (a-z) and goals (A-Z) instead")
    ren.add_argument("--agents", type=int, default=2, help="more than 2: a crowded bottleneck with that many agents")
    ren.add_argument(
        "--suite",
        choices=["lifelong-mazes", "lifelong-random", "lifelong-warehouse", *SUITE_ALIASES],
        help="a lifelong benchmark map instead: --seed is the map (the warehouse: the instance)",
    )
    ren.add_argument("--steps", type=int, help="episode limit (default: 2L + 100, or 256 with --map)")
    ren.add_argument("--greedy", action="store_true")
    ren.add_argument("--shield", choices=["pibt"], help="the policy's choices through CS-PIBT (see eval --shield)")
    ren.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: adapt to the load)")
    ren.add_argument("--out", default="episode.svg", help="*.svg or *.gif")
    ren.set_defaults(func=_render)
    mem = sub.add_parser("analyze-memory", help="memory cosine distance against grid distance of the two agents")
    mem.add_argument("--checkpoint", required=True)
    mem.add_argument("--lengths", default="5,10,20,30", help="corridor lengths of the episodes")
    mem.add_argument("--seeds", type=int, default=10, help="test seeds 0..seeds-1 per length")
    mem.add_argument("--agents", type=int, default=2, help="more than 2: crowded bottlenecks with that many agents")
    mem.add_argument("--out", default="memory", help="folder for the plot and the JSON summary")
    mem.set_defaults(func=_analyze_memory)
    qs = sub.add_parser("quickstart", help="train SRMT and RMT (sparse reward), evaluate, plot, animate")
    qs.add_argument("--out", default="quickstart", help="output folder")
    qs.add_argument("--steps", type=count, default=6_000_000, help="training agent-steps per method")
    qs.add_argument("--cores", default="srmt,rmt", help="methods to train, comma-separated")
    qs.add_argument("--lengths", help="test corridor lengths (default: those of the bottleneck-quick suite)")
    qs.add_argument("--seed", type=int, default=1)
    qs.add_argument("--eval-every", type=int, default=100, help="updates between evaluations on the training maps")
    qs.set_defaults(func=_quickstart)
    from .sweep import PARK_EVERY_S, REGIME_DOCS, REGIMES, STOP_WHEN_SOLVED

    regimes = "; ".join(f"{k}: {v}" for k, v in REGIME_DOCS.items())
    sw = sub.add_parser(
        "sweep",
        help="a grid of training runs (cores x rewards x seeds x regimes), evaluated on the test suite",
        description=f"Regimes -- {regimes}. Every run trains to --total-steps or stops once the training-map "
        f"evaluation scored CSR 1.0 {STOP_WHEN_SOLVED} times in a row. Re-run the same command to continue.",
    )
    sw.add_argument(
        "--algos",
        default="ppo",
        help="comma-separated: ppo (with each of --cores), qplex, mamba (one "
        "run per reward x seed x regime each, core names 'qplex' and 'mamba'; MAMBA at its small size)",
    )
    sw.add_argument("--cores", default="srmt,rmt,attention,gru,empty", help="comma-separated (PPO's cores)")
    sw.add_argument("--rewards", default="sparse,moving_negative,directional", help="comma-separated")
    sw.add_argument("--seeds", default="1,2,3", help="training seeds, comma-separated")
    sw.add_argument("--regimes", default="ours,paper", help=f"comma-separated: {', '.join(REGIMES)}")
    sw.add_argument("--jobs", type=int, default=2, help="runs at a time (threads are split between them)")
    sw.add_argument("--threads", type=int, help="intra-op threads per run (default: the cores split between the "
                    "jobs; 0: adapt to the load, for a sweep beside other work)")  # fmt: skip
    sw.add_argument("--total-steps", type=count, help="agent-steps per run, e.g. 2e7 (default 20,000,000, the paper's)")
    sw.add_argument("--out", default="sweeps/fig2", help="records, summaries and progress.md (commit these)")
    sw.add_argument("--work", help="run folders (default runs/sweeps/<name of --out>)")
    sw.add_argument("--dry-run", action="store_true", help="print the grid and an estimated time, run nothing")
    sw.add_argument("--park-every", type=float, default=PARK_EVERY_S, metavar="SECONDS",
                    help="how often the running runs' newest checkpoints are copied into OUT/inflight (default "
                    "30 min; commit it only for a sweep to continue on another machine, which resumes them from "
                    "there; 0: never, the run folders in --work resume them here)")  # fmt: skip
    sw.add_argument("--executor", default="local", metavar="local|dask://HOST:PORT",
                    help="where the runs train: this machine's process pool (--jobs at a time), or the workers of "
                    "a Dask distributed scheduler (one task per run; --work and --out on a filesystem every "
                    "worker sees; pip install 'srmt[dask]')")  # fmt: skip
    sw.add_argument(
        "--ship",
        metavar="DIR",
        help="then copy the best seed's best.pt of every finished (regime, reward, core) to DIR "
        "(best by training-map evaluation): <core>-<reward>.pt for the ours regime, <core>-crowd-<reward>.pt, "
        "<core>-lifelong-mazes.pt, <core>-follower-lifelong-mazes.pt, <core>-imitation-lifelong-mazes.pt",
    )
    sw.set_defaults(func=_sweep)
    models = sub.add_parser("models", help="parameter counts of every core at every model size")
    models.set_defaults(func=_models)
    ex = sub.add_parser("export", help="a checkpoint's policy as one ONNX step (any core), checked by onnxruntime")
    ex.add_argument("--checkpoint", required=True, help="a run folder or checkpoint file")
    ex.add_argument("--out", required=True, help="the .onnx file to write")
    ex.add_argument("--check-episodes", type=int, default=4, help="test episodes of the checkpoint's task played "
                    "by both PyTorch and onnxruntime to compare every output (0: no check)")  # fmt: skip
    ex.set_defaults(func=_export)
    fl = sub.add_parser("import-follower-lite", help="Follower's published FollowerLite weights (ONNX) as a checkpoint")
    fl.add_argument("onnx", help="follower-lite.onnx (learn-to-follow's model/follower-lite; a copy in checkpoints/)")
    fl.add_argument("--out", required=True, help="the checkpoint to write (.pt)")
    fl.set_defaults(func=_import_follower_lite)
    au = sub.add_parser("import-authors", help="a checkpoint of the authors' trainer (benchmarks/authors) as ours")
    au.add_argument("checkpoint", help="their sample-factory checkpoint, RUN/checkpoint_p0/*.pth (srmt, rmt or empty)")
    au.add_argument("--config", help="their run's config.json (default: RUN/config.json beside checkpoint_p0)")
    au.add_argument("--out", required=True, help="the checkpoint to write (.pt)")
    au.set_defaults(func=_import_authors)
    return parser


def main(argv: list[str] | None = None) -> int:
    import os

    code = _main(argv)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        # A torchrun process whose work is done and whose process group is destroyed can still abort in
        # the interpreter's teardown ("terminate called without an active exception", from gloo's C++
        # threads; seen in CI, about one run in ten under load): leave without the C++ destructors.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _main(argv: list[str] | None) -> int:
    import os

    from .runfolder import Interrupted

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except Interrupted as stop:
        if os.environ.get("RANK", "0") == "0":  # one message for a distributed run, from rank 0
            print(f"srmt: {stop}", file=sys.stderr)
        return 128 + stop.signum
    except KeyboardInterrupt:
        print("srmt: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, FileNotFoundError, RuntimeError) as err:
        text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"srmt: error: {text}", file=sys.stderr)
        return 2
    except PermissionError as err:
        print(f"srmt: error: cannot write {err.filename}: permission denied", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (``srmt report ... | head``): nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so exit's flush cannot fail again
        return 141
    except OSError as err:
        print(f"srmt: error: {err.filename or ''}: {err.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
