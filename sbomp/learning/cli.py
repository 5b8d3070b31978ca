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
        from sbomp.cli import _load_any_scenario
        from sbomp.learning.representation import RepresentationConfig, build_grid, plot_situation
        from sbomp.planner import PlanningInstance

        sc = _load_any_scenario(args.scenario)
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
    pd = sub.add_parser("dataset", help="datasets of labelled search states for h_ML")
    pd.add_argument("action", choices=["generate", "report", "grid"])
    pd.add_argument("data", nargs="?", help="report: the dataset directory")
    pd.add_argument("--scenarios", type=int, default=100, help="generate: random scenarios")
    pd.add_argument("--seed", type=int, default=0)
    pd.add_argument("--mode", choices=["paper", "exact"], default="exact")
    pd.add_argument(
        "--workers",
        type=int,
        default=1,
        help="generate: local processes, or the workers of a local Dask cluster",
    )
    from sbomp.sweep import add_engine_arguments

    add_engine_arguments(pd)
    pd.add_argument("--per-shard", type=int, default=4, help="scenarios per shard file")
    pd.add_argument(
        "--small-fraction",
        type=float,
        default=0.25,
        help="share of scenarios on the small random lattice",
    )
    pd.add_argument("--out", default=None, help="generate: output directory; grid: PNG")
    pd.add_argument("--scenario", default=None, help="grid: scenario (JSON or builtin:NAME)")
    pd.add_argument("--cell-s", type=float, default=2.0)
    pd.add_argument("--cell-t", type=float, default=0.5)
    pd.add_argument("--quiet", action="store_true")
    pd.set_defaults(func=_dataset_entry)

    pt = sub.add_parser("train", help="train the learned heuristic h_ML on a dataset")
    pt.add_argument("data")
    pt.add_argument("--out", required=True, help="checkpoint (.pt; a .json twin is written)")
    pt.add_argument("--epochs", type=int, default=60)
    pt.add_argument("--batch-size", type=int, default=2048)
    pt.add_argument("--lr", type=float, default=3e-3)
    pt.add_argument("--seed", type=int, default=0)
    pt.add_argument("--val-fraction", type=float, default=0.15)
    pt.add_argument("--patience", type=int, default=8)
    pt.add_argument("--threads", type=int, default=2)
    pt.add_argument(
        "--quantile-dp",
        type=float,
        default=0.5,
        help="quantile of h_* the h_DP head predicts (pinball loss; 0.5: the median)",
    )
    pt.add_argument("--quantile-st", type=float, default=0.9, help="the same for h_ST")
    pt.add_argument(
        "--dead-threshold",
        type=float,
        default=-1.0,
        help="dead-end logit above which the planner uses eps h_A",
    )
    pt.add_argument(
        "--no-walks",
        action="store_true",
        help="situation features only (no anchor walks, no certificates)",
    )
    pt.add_argument(
        "--stream",
        action="store_true",
        help="read the dataset shard by shard (datasets larger than memory; features cached "
        "in DATA/features-*/); batches shuffled within windows of shards",
    )
    pt.add_argument(
        "--window-shards",
        type=int,
        default=8,
        help="--stream: shards held (and shuffled together) at a time",
    )
    pt.add_argument("--quiet", action="store_true")
    pt.set_defaults(func=cmd_train)


def _dataset_entry(args: argparse.Namespace) -> int:
    from sbomp.cli import UsageError

    if args.action == "generate" and not args.out:
        raise UsageError("dataset generate: --out DIR is required")
    if args.action == "report" and not args.data:
        raise UsageError("dataset report: the dataset directory DATA is required")
    if args.action == "grid" and not (args.scenario and args.out):
        raise UsageError("dataset grid: --scenario and --out PNG are required")
    return cmd_dataset(args)
