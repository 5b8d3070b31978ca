"""Subcommands ``sbomp dataset generate|report|grid`` and ``sbomp train`` (registered by
:mod:`sbomp.cli`). Heavy imports (torch, h5py) happen inside the commands."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def cmd_dataset(args: argparse.Namespace) -> int:
    from sbomp.learning.dataset import DatasetConfig, generate, label_distance

    if args.action == "generate":
        cfg = DatasetConfig(
            scenarios=args.scenarios,
            seed=args.seed,
            mode=args.mode,
            per_shard=args.per_shard,
            small_fraction=args.small_fraction,
        )
        from sbomp.sweep import engine_from_args

        engine = engine_from_args(args, workers=args.workers)
        try:
            m = generate(cfg, args.out, engine=engine, progress=not args.quiet)
        except KeyboardInterrupt:
            print(
                f"interrupted: complete shards kept in {args.out}; run again to resume",
                file=sys.stderr,
            )
            return 130
        c = m["counts"]
        print(
            f"{args.out}: {c['scenarios']} scenarios in {c['shards']} shards, {c['rows']} rows "
            f"({c['dead_ends']} labelled dead ends), config {m['config_hash']}"
        )
        from sbomp.sweep import SweepReport

        print(SweepReport.from_dict(m["runs"][-1]).line())
        for f in m["failures"]:
            print(f"  shard {f['shard']} failed ({f['kind']}): {f['error']}", file=sys.stderr)
        return 1 if m["failures"] else 0
    if args.action == "report":
        rep = label_distance(args.data)
        print(json.dumps(rep, indent=1))
        return 0
    if args.action == "grid":
        from sbomp.api import open_scenario
        from sbomp.learning.representation import RepresentationConfig, build_grid, plot_situation
        from sbomp.planner import PlanningInstance

        sc = open_scenario(args.scenario)
        inst = PlanningInstance(sc)
        grid_cfg = RepresentationConfig(cell_s=args.cell_s, cell_t=args.cell_t)
        grid = build_grid(inst.lattice, grid_cfg)
        node = (sc.ego.t, sc.ego.s, sc.ego.v, sc.ego.lane)
        plot_situation(
            grid,
            args.out,
            title=f"{sc.name}: situation grid",
            node=node,
            horizon_t=sc.ego.t + sc.planning.horizon_t,
        )
        print(f"grid {grid.channels.shape} written to {args.out}")
        return 0
    raise AssertionError(args.action)


def cmd_train(args: argparse.Namespace) -> int:
    from sbomp.learning.train import TrainConfig, train

    cfg = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        val_fraction=args.val_fraction,
        patience=args.patience,
        threads=args.threads,
        quantile_dp=args.quantile_dp,
        quantile_st=args.quantile_st,
        dead_threshold=args.dead_threshold,
    )
    rep = None
    if args.no_walks:
        from dataclasses import replace

        from sbomp.learning.dataset import load_manifest
        from sbomp.learning.representation import RepresentationConfig

        m = load_manifest(args.data)
        rep = replace(RepresentationConfig.from_dict(m["config"]["representation"]), walks=False)
    result = train(
        args.data,
        args.out,
        cfg,
        progress=not args.quiet,
        representation=rep,
        stream=args.stream,
        window=args.window_shards,
    )
    for anchor, m in result["metrics"].items():
        if "val_mae_ratio" not in m:
            print(f"{anchor}: no rows to train on ({m['rows_certified']} certified)")
            continue
        print(
            f"{anchor}: val MAE(ratio) {m['val_mae_ratio']:.4f}  below anchor "
            f"{m['val_below_anchor']:.3f}  dead-end acc {m['val_dead_accuracy']:.3f}  "
            f"epochs {m['epochs']}  ({m['rows_train']} rows, {m['rows_certified']} certified)"
        )
    print(f"checkpoint written to {args.out} (+ {result['json']})")
    return 0


def register(sub: Any) -> None:
    """Add ``dataset`` and ``train`` to the ``sbomp`` subcommands."""
    _add_dataset_parser(sub)
    _add_train_parser(sub)


def _add_dataset_parser(sub: Any) -> None:
    from sbomp.cli_checks import float_at_least, int_at_least

    pd = sub.add_parser("dataset", help="datasets of labelled search states for h_ML")
    pd.add_argument("action", choices=["generate", "report", "grid"], help="what to do")
    pd.add_argument("data", nargs="?", help="report: the dataset directory")
    pd.add_argument(
        "--scenarios",
        type=int_at_least(1),
        default=100,
        help="generate: number of random scenarios, >= 1 (default: 100)",
    )
    pd.add_argument(
        "--seed",
        type=int_at_least(0),
        default=0,
        help="generate: seed of the random scenarios, >= 0 (default: 0)",
    )
    pd.add_argument(
        "--mode",
        choices=["paper", "exact"],
        default="exact",
        help="generate: labels of every reachable state by exact backward induction (exact), "
        "or the paper's exhaustive search of Algorithm 1 (paper) (default: exact)",
    )
    pd.add_argument(
        "--workers",
        type=int_at_least(1),
        default=1,
        help="generate: local processes, or the workers of a local Dask cluster, >= 1 (default: 1)",
    )
    from sbomp.sweep import add_engine_arguments

    add_engine_arguments(pd)
    pd.add_argument(
        "--per-shard",
        type=int_at_least(1),
        default=4,
        help="generate: scenarios per shard file, >= 1 (default: 4)",
    )
    pd.add_argument(
        "--small-fraction",
        type=float_at_least(0.0),
        default=0.25,
        help="generate: share of scenarios on the small random lattice, in [0, 1] (default: 0.25)",
    )
    pd.add_argument("--out", default=None, help="generate: output directory; grid: PNG file")
    pd.add_argument("--scenario", default=None, help="grid: scenario (JSON or builtin:NAME)")
    pd.add_argument(
        "--cell-s",
        type=float_at_least(0.0, open_lo=True),
        default=2.0,
        help="grid: cell length along the road [m], > 0 (default: 2)",
    )
    pd.add_argument(
        "--cell-t",
        type=float_at_least(0.0, open_lo=True),
        default=0.5,
        help="grid: cell duration [s], > 0 (default: 0.5)",
    )
    pd.add_argument("--quiet", action="store_true", help="no progress line")
    pd.set_defaults(func=_dataset_entry)


def _add_train_parser(sub: Any) -> None:
    from sbomp.cli_checks import float_at_least, int_at_least

    pt = sub.add_parser("train", help="train the learned heuristic h_ML on a dataset")
    pt.add_argument("data", help="the dataset directory (sbomp dataset generate)")
    pt.add_argument("--out", required=True, help="checkpoint (.pt; a .json twin is written)")
    pt.add_argument(
        "--epochs", type=int_at_least(1), default=60, help="most training epochs (default: 60)"
    )
    pt.add_argument(
        "--batch-size", type=int_at_least(1), default=2048, help="rows per batch (default: 2048)"
    )
    pt.add_argument(
        "--lr",
        type=float_at_least(0.0, open_lo=True),
        default=3e-3,
        help="Adam learning rate (default: 0.003)",
    )
    pt.add_argument("--seed", type=int_at_least(0), default=0, help="training seed (default: 0)")
    pt.add_argument(
        "--val-fraction",
        type=float_at_least(0.0),
        default=0.15,
        help="share of scenarios held out for validation (default: 0.15)",
    )
    pt.add_argument(
        "--patience",
        type=int_at_least(1),
        default=8,
        help="epochs without validation improvement before stopping (default: 8)",
    )
    pt.add_argument(
        "--threads", type=int_at_least(1), default=2, help="torch CPU threads (default: 2)"
    )
    pt.add_argument(
        "--quantile-dp",
        type=float,
        default=0.5,
        help="quantile of h_* the h_DP head predicts (pinball loss; default: 0.5, the median)",
    )
    pt.add_argument(
        "--quantile-st", type=float, default=0.9, help="the same for h_ST (default: 0.9)"
    )
    pt.add_argument(
        "--dead-threshold",
        type=float,
        default=-1.0,
        help="dead-end logit above which the planner uses eps h_A (default: -1)",
    )
    pt.add_argument(
        "--no-walks",
        action="store_true",
        help="situation features only (no anchor walks, no certificates; default: with walks)",
    )
    pt.add_argument(
        "--stream",
        action="store_true",
        help="read the dataset shard by shard (datasets larger than memory; features cached "
        "in DATA/features-*/); batches shuffled within windows of shards",
    )
    pt.add_argument(
        "--window-shards",
        type=int_at_least(1),
        default=8,
        help="--stream: shards held (and shuffled together) at a time, >= 1 (default: 8)",
    )
    pt.add_argument("--quiet", action="store_true", help="no progress line")
    pt.set_defaults(func=cmd_train)


def _dataset_entry(args: argparse.Namespace) -> int:
    from sbomp.cli_checks import UsageError

    if args.action == "generate" and not args.out:
        raise UsageError("dataset generate: --out DIR is required")
    if args.action == "report" and not args.data:
        raise UsageError("dataset report: the dataset directory DATA is required")
    if args.action == "grid" and not (args.scenario and args.out):
        raise UsageError("dataset grid: --scenario and --out PNG are required")
    return cmd_dataset(args)
