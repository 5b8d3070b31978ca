"""The learned heuristic h_ML: representation, datasets (paper and exact mode), shards and
resumption, training, checkpoints, and the epsilon bound of the clamped h_ML in the search."""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sbomp.learning.certificate import start_certificate
from sbomp.learning.dataset import (
    DatasetConfig,
    DatasetError,
    _decode,
    _paper_labels,
    generate,
    iter_scenarios,
    label_distance,
    load_manifest,
    read_shard,
    scenario_record,
    scenario_scalars,
    write_shard,
)
from sbomp.learning.features import anchor_context, batch_features, feature_names, walk_value
from sbomp.learning.heuristic import (
    DEFAULT_CHECKPOINT,
    CheckpointError,
    MlpWeights,
    anchor_walks,
    load_checkpoint,
    mlp_forward,
    plan_with_learned_heuristic,
    situation_of,
)
from sbomp.learning.representation import (
    BAN,
    RED,
    VEHICLE,
    RepresentationConfig,
    build_grid,
    build_situation,
    instance_scalars,
    plot_situation,
    situation_of_lattice,
)
from sbomp.learning.search_config import preset, rollout_budget
from sbomp.model import min_energy_per_metre
from sbomp.plan import load_plan
from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.search_types import IncumbentRule
from sbomp.suite import builtin_scenario, random_scenario

TINY = dict(per_shard=2, small_fraction=1.0, rows_search=300, rows_uniform=100, rows_paper=400)


def _tiny(n: int = 4, seed: int = 9, mode: str = "exact") -> DatasetConfig:
    return DatasetConfig(scenarios=n, seed=seed, mode=mode, **TINY)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hml") / "exact"
    generate(_tiny(seed=9), out, workers=1, progress=False)
    return out


def _shard_content(path: Path) -> dict[str, Any]:
    sh = read_shard(path)
    return {
        "meta": sh["meta"],
        "nodes": {k: v.tolist() for k, v in sh["nodes"].items()},
        "scenarios": [
            (s["attrs"], None if s["grid"] is None else s["grid"].channels.tolist())
            for s in sh["scenarios"]
        ],
    }


# ------------------------------------------------------------------------ representation


def test_situation_grid_marks_vehicles_lights_and_bans(tmp_path: Path) -> None:
    cfg = RepresentationConfig()
    for name in ("queue_at_light", "lane_change_ban", "dense_3_lane"):
        sc = builtin_scenario(name)
        L = PlanningInstance(sc).lattice
        grid = build_grid(L, cfg)
        ch = grid.channels
        assert ch.shape[:2] == (4, sc.road.lanes)
        # a vehicle's safety envelope is marked at t0 around its position
        o = sc.others[0]
        lane = o.trajectory[0].lane if o.sampled else o.lane
        s0 = o.trajectory[0].s if o.sampled else o.s
        c = int((s0 - 1.0 - grid.origin_s) // cfg.cell_s)
        assert ch[VEHICLE, lane, 0, c] == 1
        if sc.traffic_lights:
            tl = sc.traffic_lights[0]
            c = int((tl.s - grid.origin_s) // cfg.cell_s)
            assert ch[RED, :, 0, c].all()  # closed at t0
            t_open = tl.closed[0][1] + 1.0
            assert not ch[RED, :, int(round(t_open / cfg.cell_t)), c].any()
        if sc.road.no_lane_change:
            z = sc.road.no_lane_change[0]
            c = int(((z.start + z.end) / 2 - grid.origin_s) // cfg.cell_s)
            assert ch[BAN, 0, 0, c] == 1
        plot_situation(grid, tmp_path / f"{name}.png", title=name, node=(0.0, 0.0, 10.0, 0))
        assert (tmp_path / f"{name}.png").stat().st_size > 1000


def test_representation_is_physical() -> None:
    """The same physical situation on two lattices gives the same situation features."""
    sc = builtin_scenario("overtake_2_lanes")
    cfg = RepresentationConfig()
    feats = []
    for da in (0.5, 1.0):
        inst = PlanningInstance(sc.with_planning(da=da))
        S = situation_of(inst, cfg)
        L = inst.lattice
        # the state t = 2 s, s = s_base + 20 m, v = 12 m/s, lane 0
        j = int(round(20.0 / L.ds))
        k = int(round(12.0 / L.dv))
        A = anchor_context(L, inst.free_cost_to_go(), None, min_energy_per_metre(sc.vehicle))
        X, *_ = batch_features(S, L, A, np.array([[2, 0, 0, j, k]]), len(feature_names(cfg)))
        feats.append(X[0, 13:40])  # gaps, lights, bans, limits
    np.testing.assert_allclose(feats[0], feats[1], atol=1e-6)


def test_planner_tables_are_the_grid_tables() -> None:
    """The planner's look-up tables, computed from the lattice without a grid, are those of
    the grid (the dataset's and the plots' representation), array by array; a lane-change
    scenario with lights and bans, three lanes of traffic, and random scenarios."""
    cfg = RepresentationConfig()
    scenarios = [builtin_scenario(n) for n in ("queue_at_light", "lane_change_ban", "dense_3_lane")]
    scenarios += [random_scenario(seed, small=False) for seed in range(700_000_000, 700_000_006)]
    for sc in scenarios:
        L = PlanningInstance(sc).lattice
        scalars = instance_scalars(L, min_energy_per_metre(sc.vehicle))
        direct = situation_of_lattice(L, scalars, cfg)
        from_grid = build_situation(build_grid(L, cfg), scalars, cfg)
        for name, a, b in zip(direct._fields, direct, from_grid, strict=True):
            if isinstance(a, np.ndarray):
                assert a.dtype == b.dtype and a.shape == b.shape, (sc.name, name)
                np.testing.assert_array_equal(a, b, err_msg=f"{sc.name}: {name}")
            else:
                assert a == b, (sc.name, name)
        # the rows the features can read are those of t0 + i dt + tau, the others none
        read = np.flatnonzero(direct.row_of < direct.dist_ahead.shape[1] - 1)
        assert 0 < read.size < direct.row_of.size
        assert np.array_equal(direct.row_of[read], np.arange(read.size))


@pytest.mark.parametrize(
    ("field", "value", "rule"),
    [
        ("cell_s", 0.0, "cell_s must be finite and > 0"),
        ("cell_t", math.nan, "cell_t must be finite and > 0"),
        ("behind", -1.0, "behind must be finite and >= 0"),
        ("lookahead", (0.0, -1.0), "lookahead must hold times >= 0"),
        ("gap_cap", 1e6, "gap_cap / cell_s must be <= 65000"),
    ],
)
def test_representation_config_names_the_bad_field(field: str, value: Any, rule: str) -> None:
    with pytest.raises(ValueError, match=rule.replace("(", r"\(")):
        RepresentationConfig(**{field: value})


# ----------------------------------------------------------------------------- datasets


def test_shard_round_trip(tmp_path: Path) -> None:
    cfg = _tiny(2, seed=5)
    entry = write_shard(cfg, tmp_path, 0)
    assert entry["rows"] > 0 and entry["seeds"] == [cfg.scenario_seed(0), cfg.scenario_seed(1)]
    sh = read_shard(tmp_path / entry["file"])
    assert sh["meta"]["config_hash"] == cfg.hash()
    for q in range(2):
        rec = scenario_record(cfg, q)
        got = sh["scenarios"][q]
        np.testing.assert_array_equal(got["grid"].channels, rec["grid"].channels)
        assert got["attrs"]["scenario"] == rec["attrs"]["scenario"]
        sel = sh["nodes"]["scenario"] == q
        for col, val in rec["rows"].items():
            np.testing.assert_array_equal(sh["nodes"][col][sel], val)
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))


def test_interrupted_generation_resumes_to_the_same_dataset(tmp_path: Path) -> None:
    cfg = _tiny(5, seed=11)
    a, b = tmp_path / "a", tmp_path / "b"
    m = generate(cfg, a, workers=1, progress=False, max_new_shards=1)  # "interrupted"
    assert not m["complete"] and m["counts"]["shards"] == 1
    (a / ".shard-00001.h5.half.tmp").write_bytes(b"half-written")  # as a kill would leave
    m_a = generate(cfg, a, workers=2, progress=False)  # resume, in parallel
    m_b = generate(cfg, b, workers=1, progress=False)  # uninterrupted
    # equal but for the runs (engine, workers, cost: one entry per generation run)
    assert len(m_a.pop("runs")) == 2 and len(m_b.pop("runs")) == 1
    assert m_a["complete"] and m_a == m_b
    assert not list(a.glob("*.tmp")) and not list(a.glob(".*tmp"))
    for entry in m_b["shards"]:
        assert _shard_content(a / entry["file"]) == _shard_content(b / entry["file"])
    with pytest.raises(DatasetError, match="'mode'"):
        generate(replace(cfg, mode="paper"), a, progress=False)


def test_exact_labels_are_the_oracle(tiny_data: Path) -> None:
    m = load_manifest(tiny_data)
    assert m["complete"] and m["counts"]["scenarios"] == 4
    assert m["representation_hash"] == RepresentationConfig().hash()
    rep = label_distance(tiny_data)
    assert rep["equal"] == 1.0 and rep["false_dead_ends"] == 0.0
    for scen in iter_scenarios(tiny_data):
        rows = scen["rows"]
        if not rows["i"].size:
            continue
        sc = random_scenario(int(scen["attrs"]["seed"]), small=True)
        h, _ = PlanningInstance(sc).oracle()
        np.testing.assert_array_equal(
            rows["label"], h[rows["i"], rows["lane"], rows["c"], rows["j"], rows["k"]]
        )


def test_paper_labels_follow_algorithm_1() -> None:
    """Branch labels are costs of real paths (never below h_*), exact on the optimal branch;
    every closed node off the traced branches is a dead end."""
    n_false_dead = 0
    for seed in (2, 4, 9):
        inst = PlanningInstance(random_scenario(seed, small=True))
        h, c_star = inst.oracle()
        if not math.isfinite(c_star):
            continue
        opt = inst.plan("oracle")
        inst.plan("dp", exhaust=True, options=SearchOptions(max_seconds=1e9))
        res = inst.last_search
        ids, lab = _paper_labels(res)
        idx = _decode(res.keys[ids], inst.shape, inst.lattice.n_j)
        hs = h[tuple(idx.T)]
        fin = np.isfinite(lab)
        assert np.all(lab[fin] >= hs[fin] * (1 - 1e-9) - 1e-6)
        assert not np.any(fin & np.isinf(hs))
        n_false_dead += int(np.sum(~fin & np.isfinite(hs)))
        on_path = {
            (round(x.t, 6), round(x.s, 6), round(x.v, 6), x.lane, x.to_lane) for x in opt.states[1:]
        }
        L = inst.lattice
        for (i, lane, c, j, k), lb, hv in zip(idx, lab, hs, strict=True):
            d = 0 if c == 0 else (-1 if c < L.lc_steps else 1)
            key = (
                round(L.t0 + i * L.dt, 6),
                round(L.s_base + j * L.ds, 6),
                round(k * L.dv, 6),
                int(lane),
                int(lane + d),
            )
            if key in on_path:
                assert lb == pytest.approx(hv, rel=1e-9, abs=1e-6)
    assert n_false_dead > 0  # the paper's labels call reachable states dead ends


def test_paper_mode_dataset(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    generate(_tiny(3, seed=4, mode="paper"), out, progress=False)
    rep = label_distance(out)
    assert rep["rows"] > 0 and rep["below_exact"] == 0 and rep["missed_dead_ends"] == 0.0


def test_stored_grid_gives_the_live_features(tiny_data: Path) -> None:
    rep = RepresentationConfig()
    n_f = len(feature_names(rep))
    for scen in list(iter_scenarios(tiny_data))[:2]:
        rows = scen["rows"]
        sc = random_scenario(int(scen["attrs"]["seed"]), small=True)
        inst = PlanningInstance(sc)
        L = inst.lattice
        idx = np.stack([rows[c].astype(np.int64) for c in ("i", "lane", "c", "j", "k")], axis=1)
        S_stored = build_situation(scen["grid"], scenario_scalars(scen["attrs"]), rep)
        S_live = situation_of(inst, rep)
        e = min_energy_per_metre(sc.vehicle)
        X1, *_ = batch_features(
            S_stored, L, anchor_context(L, inst.free_cost_to_go(), None, e), idx, n_f
        )
        X2, *_ = batch_features(
            S_live, L, anchor_context(L, inst.free_cost_to_go(), None, e), idx, n_f
        )
        np.testing.assert_array_equal(X1, X2)
        assert instance_scalars(L, e) == pytest.approx(json.loads(scen["attrs"]["scalars"]))


# ------------------------------------------------------------------- training, checkpoints


@pytest.fixture(scope="module")
def tiny_checkpoint(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("torch")
    from sbomp.learning.train import TrainConfig, train

    out = tmp_path_factory.mktemp("ck") / "tiny.pt"
    train(tiny_data, out, TrainConfig(epochs=2, batch_size=256), progress=False)
    return out


def test_training_writes_a_usable_deterministic_checkpoint(
    tiny_data: Path, tiny_checkpoint: Path, tmp_path: Path
) -> None:
    from sbomp.learning.train import TrainConfig, train

    meta = json.loads(tiny_checkpoint.with_suffix(".json").read_text())
    assert sum(meta["metrics"][a]["rows_train"] for a in ("dp", "st")) > 0
    for anchor in ("dp", "st"):
        m = meta["metrics"][anchor]
        assert m["epochs"] <= 2
        if m["rows_train"] and m["rows_val"]:
            assert {"val_mae_ratio", "val_below_anchor", "val_dead_accuracy"} <= set(m)
    again = tmp_path / "again.pt"
    train(tiny_data, again, TrainConfig(epochs=2, batch_size=256), progress=False)
    assert json.loads(again.with_suffix(".json").read_text())["weights"] == meta["weights"]
    ck_json = load_checkpoint(tiny_checkpoint.with_suffix(".json"))
    tiny_checkpoint.with_suffix(".json").rename(tmp_path / "moved.json")  # force torch loading
    ck_pt = load_checkpoint(tiny_checkpoint)
    for a in ("dp", "st"):
        for x, y in zip(ck_json.weights[a], ck_pt.weights[a], strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-12)
    (tmp_path / "moved.json").rename(tiny_checkpoint.with_suffix(".json"))


@pytest.mark.parametrize(
    ("field", "value"),
    [("quantile_st", 1.0), ("quantile_dp", 0.0), ("lr", float("nan")), ("epochs", 0)],
)
def test_train_config_refuses_bad_values(field: str, value: float) -> None:
    from sbomp.learning.train import TrainConfig

    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value})


def test_numba_inference_matches_torch(tiny_checkpoint: Path) -> None:
    import torch

    from sbomp.learning.model import HMLNet, ModelConfig

    meta = torch.load(tiny_checkpoint, weights_only=True)
    net = HMLNet(ModelConfig.from_dict(meta["model"]))
    net.load_state_dict(meta["state_dict"])
    ck = load_checkpoint(tiny_checkpoint.with_suffix(".json"))
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, len(meta["features"]))).astype(np.float32)
    for a in ("dp", "st"):
        with torch.no_grad():
            z, logit = net(torch.from_numpy(X), a)
        W = ck.weights[a]
        h1, h2 = np.zeros(W[0].shape[0]), np.zeros(W[2].shape[0])
        for r in range(len(X)):
            zz, ll = mlp_forward(MlpWeights(*W), X[r].astype(np.float64), h1, h2)
            assert zz == pytest.approx(float(z[r]), abs=1e-4)
            assert ll == pytest.approx(float(logit[r]), abs=1e-4)


def test_mismatched_checkpoint_is_refused(tmp_path: Path) -> None:
    meta = json.loads(DEFAULT_CHECKPOINT.read_text())
    # a checkpoint trained on another representation, asked for the default one
    other = dict(meta, representation=dict(meta["representation"], cell_s=1.0))
    other["representation_hash"] = RepresentationConfig.from_dict(other["representation"]).hash()
    p = tmp_path / "other.json"
    p.write_text(json.dumps(other))
    with pytest.raises(CheckpointError, match="'cell_s' is 1.0 in the checkpoint, 2.0 requested"):
        load_checkpoint(p, expect=RepresentationConfig())
    inst = PlanningInstance(builtin_scenario("overtake_2_lanes"))
    with pytest.raises(CheckpointError, match="cell_s"):
        plan_with_learned_heuristic(inst, checkpoint=str(p), expect=RepresentationConfig())
    # a config that does not match its own hash
    bad = dict(meta, representation=dict(meta["representation"], cell_s=1.0))
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(CheckpointError, match="representation_hash"):
        load_checkpoint(tmp_path / "bad.json")
    # features of another version of the code
    old = dict(meta, representation=dict(meta["representation"], version=0))
    old["representation_hash"] = RepresentationConfig.from_dict(old["representation"]).hash()
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(CheckpointError, match="representation.version"):
        load_checkpoint(tmp_path / "old.json")
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "missing.pt")


# -------------------------------------------------------------------------- the search


def _problems(inst: PlanningInstance, plan: Any, c_star: float) -> list[str]:
    try:
        from verification.properties import plan_problems
    except ImportError:  # pragma: no cover - the verification package is optional here
        return []
    return list(plan_problems(inst, plan, c_star))


def test_clamped_h_ml_is_within_epsilon_of_the_optimum() -> None:
    """Shipped checkpoint, reopening on: cost <= eps C* on generated scenarios, plans re-checked
    by the independent checker, certified lower bounds <= C*."""
    n_feasible = 0
    evaluated = {True: 0, False: 0}
    for seed in range(7000, 7020):
        inst = PlanningInstance(random_scenario(seed, small=True))
        c_star = inst.oracle()[1]
        n_feasible += math.isfinite(c_star)
        for anchor in ("dp", "st"):
            for eps in (1.1, 1.5):
                for certify in (False, True):
                    plan = plan_with_learned_heuristic(
                        inst, epsilon=eps, anchor=anchor, certify_start=certify
                    )
                    where = (seed, anchor, eps, certify)
                    assert plan.heuristic == f"ml-{anchor}"
                    assert not _problems(inst, plan, c_star), where
                    evaluated[certify] += plan.stats["evaluations"] > 0
                    if math.isinf(c_star):
                        assert plan.status == "infeasible"
                        continue
                    if plan.status == "optimal":  # the start certificate (CONVENTIONS 19)
                        assert certify and plan.stats["evaluations"] == 0, where
                        assert plan.stats["certified_start"] == 1, where
                        assert plan.cost == pytest.approx(c_star, rel=1e-9)
                    else:
                        assert plan.status == "bounded", where
                    assert plan.cost <= eps * c_star * (1 + 1e-9) + 1e-6, where
                    assert plan.lower_bound <= c_star * (1 + 1e-9) + 1e-6
                    assert {"inference_seconds", "table_seconds"} <= set(plan.stats)
    assert n_feasible >= 10
    assert evaluated[False] >= 10  # the model itself was searched with (20 of 80 runs)


def test_start_certificate_plans_are_optimal_and_memoise_the_own_walks() -> None:
    """A certified start is the anchor's optimal plan (cost C*, accepted by the checker, one
    expansion per step); the walks it memoises are bit for bit those own_walk computes (the
    features of the search that follows read them)."""
    n_certified = {"dp": 0, "st": 0}
    n_not = {"dp": 0, "st": 0}
    n_within = {"dp": 0, "st": 0}
    for seed in range(7000, 7030):
        inst = PlanningInstance(random_scenario(seed, small=True))
        c_star = inst.oracle()[1]
        for anchor in ("dp", "st"):
            walks = anchor_walks(inst, anchor)
            ok, lower, upper = start_certificate(inst.lattice, walks.ctx)[:3]
            memo = np.array(walks.ctx.walk_memo)
            assert lower <= c_star * (1 + 1e-9) + 1e-6
            assert not upper < c_star * (1 - 1e-9) - 1e-6  # U is a real plan's cost
            fresh = anchor_walks(inst, anchor)
            cells = np.argwhere(memo != 0.0)
            assert len(cells) > 0 or not math.isfinite(lower)
            for i, lane, c, j, k in cells[:200]:
                again = walk_value(inst.lattice, fresh.ctx, i, lane, c, j, k)
                assert again + 1.0 == memo[i, lane, c, j, k] or (
                    math.isinf(again) and math.isinf(memo[i, lane, c, j, k])
                ), (seed, anchor)
            plan = plan_with_learned_heuristic(inst, epsilon=1.5, anchor=anchor, incumbent=False)
            # settled by the certificate: an optimal walk, or no plan at all (LB = inf)
            assert plan.stats["certified_start"] == int(bool(ok) or not math.isfinite(lower))
            if not math.isfinite(lower):
                assert plan.status == "infeasible" and math.isinf(c_star), (seed, anchor)
            if ok:
                n_certified[anchor] += 1
                assert plan.status == "optimal"
                assert plan.cost == pytest.approx(c_star, rel=1e-9)
                assert plan.stats["expanded"] == len(plan.actions)
                assert plan.stats["evaluations"] == 0
                assert not _problems(inst, plan, c_star), (seed, anchor)
            else:
                n_not[anchor] += math.isfinite(c_star)
            # the incumbent rule at the start (CONVENTIONS 20): a walk of cost U <= eps LB,
            # from any first step with g + h_A <= eps LB
            upper = start_certificate(inst.lattice, anchor_walks(inst, anchor).ctx, 1.5)[2]
            within = math.isfinite(upper) and upper <= 1.5 * lower
            plan = plan_with_learned_heuristic(inst, epsilon=1.5, anchor=anchor)
            settled = bool(ok) or within or not math.isfinite(lower)
            assert plan.stats["certified_start"] == int(settled), (seed, anchor)
            if within and not ok:
                n_within[anchor] += 1
                assert plan.status == "bounded" and plan.cost == pytest.approx(upper, rel=1e-12)
                assert plan.cost <= 1.5 * c_star * (1 + 1e-9), (seed, anchor)
                assert plan.lower_bound <= c_star * (1 + 1e-9), (seed, anchor)
                assert plan.stats["evaluations"] == 0
                assert not _problems(inst, plan, c_star), (seed, anchor)
    assert min(n_certified.values()) >= 5 and min(n_not.values()) >= 2, (n_certified, n_not)
    assert min(n_within.values()) >= 1, n_within


def test_start_certificate_settles_an_infeasible_start() -> None:
    """No plan exists (C* = inf): LB = inf, and h_ML says ``infeasible`` without its field and
    without a search, with the plan the anchor's A* reports (it expands the start only)."""
    inst = PlanningInstance(builtin_scenario("no_collision_free_plan"))
    assert math.isinf(inst.oracle()[1])
    for anchor in ("dp", "st"):
        plan = plan_with_learned_heuristic(inst, epsilon=1.1, anchor=anchor)
        assert plan.status == "infeasible" and plan.stats["certified_start"] == 1
        assert plan.stats["evaluations"] == 0 and plan.heuristic == f"ml-{anchor}"
        ref = inst.plan(anchor)
        assert (ref.status, ref.cost, ref.lower_bound) == (plan.status, plan.cost, plan.lower_bound)
        for key in ("expanded", "generated", "reopened", "nodes"):
            assert plan.stats[key] == ref.stats[key], key
    assert not any(k.startswith("situation-") for k in inst.build_seconds)


def test_cleanup_expansions_raise_the_lower_bound_the_incumbent_rule_needs() -> None:
    """lane_change_ban: a walk within 4.3 % of C* is known after the first expansion, but the
    h_ST lower bound starts 15 % below C* (CONVENTIONS 20). Cleanup expansions (the node of
    least g + h_A; three expansions of four by default) prove a plan sooner, with fewer model
    evaluations; every share of cleanups keeps cost <= eps C* and the lower bound <= C*, and
    the plans pass the checker."""
    inst = PlanningInstance(builtin_scenario("lane_change_ban"))
    c_star = inst.oracle()[1]
    for anchor, eps in (("st", 1.05), ("st", 1.1), ("dp", 1.1)):
        plans = {  # (without the rollout: its incumbent would be there from the start)
            n: plan_with_learned_heuristic(
                inst, epsilon=eps, anchor=anchor, cleanup=n, rollout=False
            )
            for n in (0.0, 0.25, 0.5, 0.75, 1.0)
        }
        for n, plan in plans.items():
            assert plan.cost <= eps * c_star * (1 + 1e-9), (anchor, eps, n)
            assert plan.lower_bound <= c_star * (1 + 1e-9), (anchor, eps, n)
            assert not _problems(inst, plan, c_star), (anchor, eps, n)
        assert plans[0.5].stats["incumbent"] == 1, (anchor, eps)
        assert plans[0.5].stats["expanded"] < plans[0.0].stats["expanded"], (anchor, eps)
        assert plans[0.5].stats["evaluations"] < plans[0.0].stats["evaluations"], (anchor, eps)
        if (anchor, eps) == ("st", 1.1):  # the default share
            default = plan_with_learned_heuristic(inst, epsilon=eps, anchor=anchor, rollout=False)
            assert default.stats["expanded"] == plans[0.75].stats["expanded"]
    for bad in (-0.5, 1.5, math.nan):
        with pytest.raises(ValueError, match="cleanup: must lie in"):
            plan_with_learned_heuristic(inst, epsilon=1.1, cleanup=bad)


def test_lazy_field_equals_dense_field() -> None:
    for name in ("dense_3_lane", "lane_change_ban"):
        inst = PlanningInstance(builtin_scenario(name))
        for anchor in ("dp", "st"):
            lazy = plan_with_learned_heuristic(
                inst, epsilon=1.25, anchor=anchor, certify_start=False, incumbent=False
            )
            dense = plan_with_learned_heuristic(inst, epsilon=1.25, anchor=anchor, dense=True)
            assert lazy.cost == dense.cost
            assert lazy.stats["expanded"] == dense.stats["expanded"]


def test_memo_pool_hands_back_zeroed_memory() -> None:
    """A recycled memo is all zero again: the logged cells, or all of it when the log
    overflowed; a memo of another shape reuses the memory only when it fits."""
    import numba

    from sbomp.learning.features import MemoPool, log_write

    @numba.njit
    def scribble(memo, log, count, cells):  # type: ignore[no-untyped-def]
        for q in range(cells.shape[0]):
            i, lane, c, j, k = cells[q]
            memo[i, lane, c, j, k] = 1.0 + q
            log_write(memo, log, count, i, lane, c, j, k)

    pool = MemoPool(max_bytes=1 << 24)
    shape = (3, 2, 3, 17, 11)
    rng = np.random.default_rng(0)
    for log_cap, n_cells in ((64, 40), (8, 40)):  # logged; log overflowed
        m = pool.take(shape, log_cap=log_cap)
        assert not m.array.any()
        cells = np.stack([rng.integers(0, n, n_cells) for n in shape], axis=1)
        scribble(m.array, m.log, m.count, cells)
        assert m.array.any() and int(m.count[0]) == n_cells
        base = m.base
        pool.give_back(m)
        again = pool.take(shape, log_cap=log_cap)
        assert again.base is base and not base.any() and int(again.count[0]) == 0
        pool.give_back(again)
    smaller = pool.take((3, 2, 3, 16, 11))
    assert smaller.base is base and not smaller.array.any()
    pool.give_back(smaller)
    assert pool.take((1, 1, 1, 1, 2)).base is not base  # far too large a buffer is not used
    # reserve: the memos it holds (every page written once) are the next ones taken, zeroed
    pool.reserve(shape, 3)
    held = {id(b) for b, _ in pool._free}  # noqa: SLF001
    taken = [pool.take(shape) for _ in range(3)]
    assert {id(m.base) for m in taken} <= held and not any(m.array.any() for m in taken)


def test_warm_state_index_is_the_zeroed_index_the_next_search_takes() -> None:
    inst = PlanningInstance(builtin_scenario("overtake_2_lanes"))
    inst.warm_state_index()
    index = inst._index  # noqa: SLF001
    assert index is not None and not index.any()
    before = inst.plan("dp")
    assert inst._index is index and not index.any()  # noqa: SLF001 - returned, zeroed
    inst.warm_state_index()
    assert inst._index is index and inst.plan("dp").cost == before.cost  # noqa: SLF001


def test_recycled_memos_do_not_leak_between_plans() -> None:
    """Plans reuse the memos of earlier plans (other instances, other epsilons): every plan
    equals the same plan run first in a fresh process state (memo pool emptied)."""
    from sbomp.learning import features

    names = ("dense_3_lane", "lane_change_ban", "queue_at_light")
    runs = [(n, a, e) for n in names for a in ("dp", "st") for e in (1.1, 1.5)]

    def plan_of(name: str, anchor: str, eps: float) -> tuple[float, int, int]:
        inst = PlanningInstance(builtin_scenario(name))
        p = plan_with_learned_heuristic(inst, epsilon=eps, anchor=anchor, certify_start=False)
        return p.cost, p.stats["expanded"], p.stats["evaluations"]

    recycled = [plan_of(*r) for r in runs]
    fresh = []
    for r in runs:
        features.MEMO_POOL._free.clear()  # noqa: SLF001 - force fresh memos
        fresh.append(plan_of(*r))
    assert recycled == fresh


def test_outside_the_support_falls_back_to_the_anchor() -> None:
    inst = PlanningInstance(
        builtin_scenario("overtake_2_lanes").with_planning(dt=5.0, horizon_t=20.0)
    )
    with pytest.warns(UserWarning, match="outside the model's support"):
        plan = plan_with_learned_heuristic(inst, epsilon=1.1, anchor="st")
    assert plan.heuristic == "ml-st(fallback)"
    assert plan.cost == inst.plan("st").cost


def test_cli_incumbent_rule(tmp_path: Path) -> None:
    """`plan --heuristic ml`: a plan that ends with a walk (the incumbent rule, CONVENTIONS 20)
    is a whole plan the checker accepts; `--no-incumbent` searches until a terminal node."""
    from sbomp.cli import main

    inst = PlanningInstance(builtin_scenario("lane_change_ban"))
    c_star = inst.oracle()[1]
    stats = {}
    for flag in ([], ["--no-incumbent"]):
        out = tmp_path / f"p{len(flag)}.json"
        args = ["plan", "builtin:lane_change_ban", "--heuristic", "ml", "--epsilon", "1.05"]
        assert main(args + flag + ["--json", str(out)]) == 0
        plan = load_plan(out)
        assert plan.status == "bounded" and plan.cost <= 1.05 * c_star * (1 + 1e-9)
        assert not _problems(inst, plan, c_star)
        stats[bool(flag)] = plan.stats
    assert stats[False]["incumbent"] == 1 and stats[True]["incumbent"] == 0
    assert stats[False]["expanded"] < stats[True]["expanded"]


def test_cli_walk_probes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`plan --heuristic ml --anchor dp`: the walk probes (CONVENTIONS 26, on by default for
    h_DP) end queue_at_light's search earlier than `--probe 0`, both plans within eps C*;
    `--probe -1` is refused, naming the option's field, with a non-zero exit."""
    from sbomp.cli import main

    inst = PlanningInstance(builtin_scenario("queue_at_light"))
    c_star = inst.oracle()[1]
    args = ["plan", "builtin:queue_at_light", "--heuristic", "ml", "--anchor", "dp"]
    args += ["--epsilon", "1.05"]
    expanded = {}
    for flag in ([], ["--probe", "0"]):
        out = tmp_path / f"p{len(flag)}.json"
        assert main(args + flag + ["--json", str(out)]) == 0
        plan = load_plan(out)
        assert plan.cost <= 1.05 * c_star * (1 + 1e-9)
        assert not _problems(inst, plan, c_star)
        expanded[bool(flag)] = plan.stats["expanded"]
    assert expanded[False] < expanded[True]
    assert main(args + ["--probe", "-1"]) != 0
    assert "probe_every" in capsys.readouterr().err


def test_cli_plan_and_dataset(tmp_path: Path) -> None:
    from sbomp.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert (
            main(
                [
                    "plan",
                    "builtin:overtake_2_lanes",
                    "--heuristic",
                    "ml",
                    "--epsilon",
                    "1.1",
                    "--json",
                    str(tmp_path / "p.json"),
                ]
            )
            == 0
        )
    plan = json.loads((tmp_path / "p.json").read_text())
    assert plan["heuristic"] == "ml-st" and plan["status"] == "bounded"
    out = tmp_path / "d"
    assert (
        main(
            [
                "dataset",
                "generate",
                "--scenarios",
                "2",
                "--seed",
                "9",
                "--small-fraction",
                "1",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert load_manifest(out)["complete"]
    assert (
        main(
            [
                "dataset",
                "generate",
                "--scenarios",
                "2",
                "--seed",
                "9",
                "--mode",
                "paper",
                "--small-fraction",
                "1",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 2
    )


def test_walk_step_finds_a_lane_change_exactly_when_one_is_feasible() -> None:
    """The greedy step (features._greedy_step, with its early exit inside a ban zone) starts a
    lane change exactly when some action of finite anchor value passes the planner's
    step_feasible, on every state of a scenario with a ban zone."""
    import numba

    from sbomp.kernels import (
        LaneMove,
        Motion,
        Origin,
        lc_code,
        step_feasible,
        step_target,
        terminal_cost,
    )
    from sbomp.learning.features import _greedy_step, anchor_value

    @numba.njit
    def compare(L, A):  # type: ignore[no-untyped-def]
        n_m = L.m_hi - L.m_lo + 1
        checked = 0
        for i in range(L.i_horizon):
            for lane in range(L.n_lanes):
                for d in (-1, 1):
                    if not 0 <= lane + d < L.n_lanes:
                        continue
                    nl, nc = (lane + d, 0) if L.lc_steps == 1 else (lane, lc_code(L, d, 1))
                    for j in range(L.j_goal):
                        for k in range(L.n_k):
                            any_ok = False
                            s = L.s_base + j * L.ds
                            for col in range(n_m):
                                j1, k1, ok = step_target(L, j, k, col)
                                a = (L.m_lo + col) * L.da
                                s1 = L.s_base + j1 * L.ds
                                if not ok:
                                    continue
                                tc = terminal_cost(L, i + 1, j1, k1, A.vfree)
                                rest = tc if tc >= 0.0 else anchor_value(A, i + 1, j1, k1)
                                if rest < np.inf and step_feasible(
                                    L,
                                    Origin(i, lane, 0, s, k * L.dv),
                                    Motion(a, s1, j1, k1),
                                    LaneMove(nl, nc, d),
                                ):
                                    any_ok = True
                                    break
                            got = _greedy_step(L, A, i, lane, 0, j, k, d)[0] >= 0
                            if got != any_ok:
                                return -1
                            checked += 1
        return checked

    inst = PlanningInstance(builtin_scenario("lane_change_ban"))
    assert inst.lattice.ban_lo.shape[0] > 0
    A = anchor_context(inst.lattice, inst.free_cost_to_go(), inst.spatiotemporal()[0], 1.0)
    assert compare(inst.lattice, A) > 0


def test_an_initial_incumbent_is_returned_by_the_start_node_once_proven() -> None:
    """The kernel's ``inc_init`` (CONVENTIONS 23): a plan known before the search is the first
    incumbent, held by the start node; proven within eps (here any plan is, eps huge), the
    search returns goal 0 with ``stats[4]`` = 1 after expanding the start alone; the lower
    bound stays <= C*. Without one the search is A* as before."""
    inst = PlanningInstance(builtin_scenario("lane_change_ban"))
    c_star = inst.oracle()[1]
    h = inst.table("dp")
    memo = np.zeros(inst.shape)
    rule = IncumbentRule(memo, 1e9, initial=1.5 * c_star)
    res = inst.search(h, h, 1.0, SearchOptions(), defer=True, rule=rule)
    assert res.goal == 0 and res.counts.incumbent_walk == 1 and res.counts.expanded == 1
    assert res.lower_bound <= c_star * (1 + 1e-9)
    plain = inst.search(h, h, 1.0, SearchOptions(), defer=True, rule=IncumbentRule(memo, 1.0))
    assert plain.counts.incumbent_walk == 0 and plain.goal > 0
    assert plain.g[plain.goal] + plain.term[plain.goal] == pytest.approx(c_star, rel=1e-9)


def test_learned_rollout_is_a_real_plan_and_seeds_the_search() -> None:
    """The learned rollout (CONVENTIONS 23) is a lattice plan the independent checker accepts,
    of cost U >= C*, and none where no plan exists; h_ML with it returns cost <= eps C*, the
    rollout's own plan where it settles the start (U <= eps LB) or where the search proves it
    (its incumbent), and the plans pass the checker."""
    from sbomp.learning.rollout import rollout_from_start

    found = settled = seeded = 0
    for seed in range(7000, 7030):
        inst = PlanningInstance(random_scenario(seed, small=True))
        c_star = inst.oracle()[1]
        roll = rollout_from_start(inst, "dp")
        assert roll is not None
        if math.isinf(c_star):
            assert roll.status == "infeasible", seed
            continue
        if roll.status == "infeasible":
            continue
        found += 1
        assert roll.cost >= c_star * (1 - 1e-9) - 1e-6, seed
        assert not _problems(inst, roll, c_star), seed
        for eps in (1.05, 1.25):
            plan = plan_with_learned_heuristic(inst, epsilon=eps, anchor="dp", rollout=True)
            assert plan.cost <= eps * c_star * (1 + 1e-9) + 1e-6, (seed, eps)
            assert not _problems(inst, plan, c_star), (seed, eps)
            if plan.stats["rollout"]:
                assert plan.cost == pytest.approx(roll.cost, rel=1e-12), (seed, eps)
                settled += plan.stats["incumbent"] == 0
                seeded += plan.stats["incumbent"] == 1
    assert found >= 10 and settled >= 1 and seeded >= 1, (found, settled, seeded)


def test_a_search_seeded_by_the_rollout_at_cleanup_share_1_never_reads_the_model() -> None:
    """With the rollout's plan as the incumbent from the start and cleanup share 1, every
    expansion is a cleanup (g + h_A order): the lazy field is never read, and the search with
    the anchor's table as its ordering table is the same search."""
    from sbomp.learning.heuristic import anchor_walks, load_checkpoint, make_field
    from sbomp.learning.rollout import learned_rollout

    inst = PlanningInstance(builtin_scenario("queue_at_light"))
    ck = load_checkpoint(None)
    h = inst.table("dp")
    field = make_field(inst, ck, "dp", 1.05, walks=anchor_walks(inst, "dp"))
    budget = rollout_budget(preset("dp", 1.05), inst.lattice.i_horizon)
    roll = learned_rollout(field.field, inst.free_cost_to_go(), budget)
    assert math.isfinite(roll.cost)
    before = field.evaluations
    rule = IncumbentRule(field.plan_memo, 1.05, cleanup=1.0, initial=roll.cost)
    lazy = inst.search(field.field, h, 1.0, SearchOptions(), defer=True, rule=rule)
    assert field.evaluations == before
    table = inst.search(h, h, 1.0, SearchOptions(), defer=True, rule=rule)
    assert lazy.goal == table.goal and lazy.lower_bound == table.lower_bound
    assert lazy.counts == table.counts and np.array_equal(lazy.keys, table.keys)
    plan = plan_with_learned_heuristic(inst, epsilon=1.05, anchor="dp", probe_every=0)
    assert plan.stats["evaluations"] == roll.evaluations
    assert plan.stats["expanded"] == table.counts.expanded


def test_walk_probes_find_incumbents_without_the_model() -> None:
    """The walk probes (CONVENTIONS 26): queue_at_light, h_DP, eps 1.05, behind the rollout's
    incumbent at cleanup share 1. Without probes the search finds plans only at terminal
    nodes and runs until LB reaches the cheapest; every 64th cleanup expansion probing its
    node's anchor walks finds a cheaper incumbent on the way, still without one model
    evaluation, and ends the search with that walk (``stats[4]`` = 1) after fewer expansions.
    The bound holds (LB <= C*, cost <= eps C*) and the plan passes the independent checker.
    A table that is an array records nothing: probing it is the search without probes."""
    from sbomp.learning.heuristic import anchor_walks, load_checkpoint, make_field
    from sbomp.learning.rollout import learned_rollout
    from sbomp.scenario import scenario_to_dict
    from verification.checker import check_plan

    inst = PlanningInstance(builtin_scenario("queue_at_light"))
    c_star = inst.oracle()[1]
    h = inst.table("dp")
    searches = {}
    for m in (0, 64):
        field = make_field(inst, load_checkpoint(None), "dp", 1.05, walks=anchor_walks(inst, "dp"))
        budget = rollout_budget(preset("dp", 1.05), inst.lattice.i_horizon)
        roll = learned_rollout(field.field, inst.free_cost_to_go(), budget)
        assert math.isfinite(roll.cost) and roll.cost > 1.05 * c_star  # not proven by itself
        before = field.evaluations
        rule = IncumbentRule(field.plan_memo, 1.05, 1.0, initial=roll.cost, probe_every=m)
        res = inst.search(field.field, h, 1.0, SearchOptions(), defer=True, rule=rule)
        assert field.evaluations == before
        assert res.status == 0 and res.lower_bound <= c_star * (1 + 1e-9)
        searches[m] = res
    plain, probed = searches[0], searches[64]
    assert plain.counts.incumbent_walk == 0 and probed.counts.incumbent_walk == 1
    assert probed.counts.expanded < 0.9 * plain.counts.expanded
    memo = np.zeros(inst.shape)
    for m in (0, 64):
        rule = IncumbentRule(memo, 1.05, 1.0, initial=roll.cost, probe_every=m)
        table = inst.search(h, h, 1.0, SearchOptions(), defer=True, rule=rule)
        assert table.counts == plain.counts and table.goal == plain.goal
    plan = plan_with_learned_heuristic(inst, epsilon=1.05, anchor="dp", probe_every=64)
    assert plan.stats["incumbent"] == 1 and plan.stats["expanded"] == probed.counts.expanded
    assert plan.cost <= 1.05 * c_star * (1 + 1e-9)
    assert check_plan(scenario_to_dict(inst.scenario), plan.to_dict()).ok
    with pytest.raises(ValueError, match="probe_every"):
        plan_with_learned_heuristic(inst, epsilon=1.05, anchor="dp", probe_every=-1)
    with pytest.raises(ValueError, match="probe_every"):
        inst.search(h, h, 1.0, SearchOptions(), rule=IncumbentRule(memo, 1.05, probe_every=-1))


def test_a_search_stopped_by_its_budget_returns_the_cheapest_known_plan() -> None:
    """queue_at_light, h_DP, eps 1.05: the rollout's plan (CONVENTIONS 23) is not proven within
    50 expansions; the search stopped by its budget returns it (status ``budget``, the
    rollout's cost, lower bound <= C*), and the independent checker accepts it."""
    from sbomp.learning.rollout import rollout_from_start
    from sbomp.scenario import scenario_to_dict
    from verification.checker import check_plan

    inst = PlanningInstance(builtin_scenario("queue_at_light"))
    c_star = inst.oracle()[1]
    roll = rollout_from_start(inst, "dp")
    assert roll is not None and math.isfinite(roll.cost)
    options = SearchOptions(max_expansions=50)
    plan = plan_with_learned_heuristic(inst, epsilon=1.05, anchor="dp", options=options)
    assert plan.status == "budget" and plan.stats["rollout"] == 1
    assert plan.cost == pytest.approx(roll.cost, rel=1e-12)
    assert plan.lower_bound <= c_star * (1 + 1e-9)
    assert check_plan(scenario_to_dict(inst.scenario), plan.to_dict()).ok


_WARM_UP_CHECK = """
import importlib, pkgutil, warnings
from numba.core.registry import CPUDispatcher
import sbomp, sbomp.learning
from sbomp.learning.heuristic import plan_with_learned_heuristic, warm_up
from sbomp.planner import PlanningInstance
from sbomp.suite import builtin_scenario
warnings.simplefilter("ignore")
mods = [
    importlib.import_module(f"{p.__name__}.{m.name}")
    for p in (sbomp, sbomp.learning)
    for m in pkgutil.iter_modules(p.__path__)
]
def compiled():
    return {
        f"{v.py_func.__module__}.{v.py_func.__name__}": len(v.overloads)
        for m in mods
        for v in vars(m).values()
        if isinstance(v, CPUDispatcher)
    }
warm_up()
before = compiled()
for name, anchor in (
    ("no_collision_free_plan", "dp"),
    ("no_collision_free_plan", "st"),
    ("lane_change_ban", "st"),
    ("queue_at_light", "dp"),
):
    inst = PlanningInstance(builtin_scenario(name))
    plan_with_learned_heuristic(inst, epsilon=1.05, anchor=anchor)
after = compiled()
print(sorted(k for k in after if after[k] != before.get(k)))
"""


def test_warm_up_loads_every_kernel_an_h_ml_plan_calls() -> None:
    """In a fresh interpreter, after :func:`warm_up` no h_ML plan compiles or loads a kernel
    (a kernel loaded inside a timed plan costs milliseconds: an infeasible start certificate's
    ``start_safe``, the learned search's ``_retime``): plans that end by the certificate
    (infeasible), the h_ST learned search with model evaluations, and the h_DP rollout."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", _WARM_UP_CHECK],
        check=True,
        cwd=root,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
