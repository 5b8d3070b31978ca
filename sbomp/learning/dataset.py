"""Datasets of labelled search states: generation (paper and exact mode), HDF5 shards, manifest.

Each scenario ``n`` of a dataset with seed ``S`` is ``random_scenario(S * 1_000_003 + n)``
(the default lattice, or with probability ``small_fraction`` the small random lattice), and
contributes rows of lattice states ``(i, lane, c, j, k)`` with the anchors ``h_dp``, ``h_st``,
the exact optimal cost-to-horizon ``h_star`` (inf: inevitable collision) and the mode's
``label`` [J]:

* ``exact`` -- label = h_*; rows are the states the searches actually generate (A* with h_DP,
  h_ST and the oracle clamped to both bands, each within an expansion budget) plus uniform
  samples of the reachable states (random initial states for the learned heuristic);
* ``paper`` -- the paper's Algorithm 1: A* with h_DP until OPEN is empty; from the terminal
  nodes in the order the search reached them, trace each branch back, labelling every node not
  yet labelled with its cost-to-horizon g(n_h) + terminal(n_h) - g(n); every other closed node
  is labelled inf (a dead end). Rows are sampled from the closed nodes.

Storage: ``DIR/shard-NNNNN.h5`` (HDF5, one per ``per_shard`` consecutive scenarios; each
written to a temporary name and renamed, so a shard is whole or absent) holding, per scenario,
the situation grid once (``/scenarios/<n>/grid``, with the scenario JSON and the instance
scalars as attributes) and the node rows as columns (``/nodes/<column>``, ``scenario`` indexing
the scenario group). ``DIR/manifest.json`` records the configuration and its hash, the seeds,
the counts, the versions, the failed shards (with their errors) and one entry per generation
run (engine, tasks, retries, failures, CPU-seconds). Generation is a sweep (:mod:`sbomp.sweep`,
``--engine local|dask``) of one task per missing shard; shards that exist are kept, so an
interrupted run resumes; the result is the same, byte for byte, as an uninterrupted run with
the same configuration on any engine.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.astar import STATUS_BUDGET
from sbomp.learning.representation import (
    SCALAR_FIELDS,
    RepresentationConfig,
    SituationGrid,
    build_grid,
    config_difference,
    config_hash,
    instance_scalars,
)

MANIFEST = "manifest.json"
MANIFEST_SCHEMA = "sbomp.dataset/1"
SHARD_SCHEMA = "sbomp.dataset-shard/1"
MODES = ("exact", "paper")
SEED_STRIDE = 1_000_003

#: row sources
SRC_UNIFORM, SRC_SEARCH, SRC_BRANCH, SRC_DEAD = 0, 1, 2, 3

COLUMNS: dict[str, Any] = {
    "scenario": np.int32,
    "i": np.int16,
    "lane": np.int8,
    "c": np.int8,
    "j": np.int32,
    "k": np.int16,
    "h_dp": np.float64,
    "h_st": np.float64,
    "h_star": np.float64,
    "label": np.float64,
    "source": np.int8,
}


class DatasetError(ValueError):
    """A dataset directory that does not match what was asked for (the message names the field)."""


@dataclass(frozen=True)
class DatasetConfig:
    """What a dataset is: mode, scenarios and seed, sampling budgets, representation.

    rows_search / rows_uniform: rows per scenario from search-visited / uniformly drawn
    reachable states (exact mode); rows_paper: rows per scenario (paper mode);
    search_budget: expansions per sampling search; paper_budget: expansions of the exhaustive
    search (a scenario beyond it is skipped and counted).
    """

    scenarios: int
    seed: int = 0
    mode: str = "exact"
    per_shard: int = 4
    small_fraction: float = 0.25
    rows_search: int = 3000
    rows_uniform: int = 1000
    rows_paper: int = 4000
    search_budget: int = 100_000
    paper_budget: int = 4_000_000
    representation: RepresentationConfig = field(default_factory=RepresentationConfig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise DatasetError(f"mode: must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.scenarios < 1:
            raise DatasetError("scenarios: must be >= 1")
        if self.per_shard < 1:
            raise DatasetError("per_shard: must be >= 1")
        if not 0.0 <= self.small_fraction <= 1.0:
            raise DatasetError("small_fraction: must be in [0, 1]")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["representation"] = self.representation.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetConfig:
        kw = dict(d)
        kw["representation"] = RepresentationConfig.from_dict(kw["representation"])
        return cls(**kw)

    def hash(self) -> str:
        return config_hash(self.to_dict())

    @property
    def n_shards(self) -> int:
        return (self.scenarios + self.per_shard - 1) // self.per_shard

    def shard_scenarios(self, shard: int) -> range:
        return range(shard * self.per_shard, min((shard + 1) * self.per_shard, self.scenarios))

    def scenario_seed(self, n: int) -> int:
        return int(self.seed) * SEED_STRIDE + int(n)

    def scenario_small(self, n: int) -> bool:
        return bool(
            np.random.default_rng([self.scenario_seed(n), 7]).random() < self.small_fraction
        )


# ---------------------------------------------------------------------------- one scenario


def _decode(keys: np.ndarray, shape: tuple[int, ...], n_j: int) -> np.ndarray:
    """Rows (i, lane, c, j, k) of state keys (see sbomp.kernels.state_key)."""
    _, n_lanes, n_lc, _, n_k = shape
    k = keys % n_k
    rest = keys // n_k
    j = rest % n_j
    rest //= n_j
    c = rest % n_lc
    rest //= n_lc
    lane = rest % n_lanes
    i = rest // n_lanes
    return np.stack([i, lane, c, j, k], axis=1).astype(np.int64)


def _paper_labels(res: Any) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1 labels of an exhaustive search result: (node ids, labels [J])."""
    keys, g, parent, term, order = res.keys, res.g, res.parent, res.term, res.order
    n = keys.shape[0]
    label = np.full(n, np.nan)
    closed = order >= 0
    terminals = np.flatnonzero(closed & (term >= 0.0))
    terminals = terminals[np.argsort(order[terminals], kind="stable")]
    for nh in terminals:
        total = g[nh] + term[nh]
        m = int(nh)
        if np.isnan(label[m]):
            label[m] = term[nh]
        m = int(parent[m])
        while m > 0 and np.isnan(label[m]):
            label[m] = total - g[m]
            m = int(parent[m])
    ids = np.flatnonzero(closed & (term < 0.0) & (keys >= 0))
    lab = label[ids]
    return ids, np.where(np.isnan(lab), np.inf, lab)


def scenario_record(cfg: DatasetConfig, n: int) -> dict[str, Any]:
    """Grid, attributes and node rows of scenario ``n`` of a dataset (deterministic)."""
    from sbomp.graph import reachable_states
    from sbomp.model import min_energy_per_metre
    from sbomp.planner import PlanningInstance, SearchOptions
    from sbomp.scenario import ScenarioError, scenario_to_dict
    from sbomp.suite import random_scenario

    seed = cfg.scenario_seed(n)
    small = cfg.scenario_small(n)
    sc = random_scenario(seed, small=small)
    rng = np.random.default_rng([seed, 12345])
    attrs: dict[str, Any] = {
        "seed": seed,
        "small": small,
        "name": sc.name,
        "scenario": json.dumps(scenario_to_dict(sc)),
    }
    try:
        inst = PlanningInstance(sc)
        inst.oracle()
    except ScenarioError as e:
        attrs["skipped"] = str(e)
        return {"attrs": attrs, "grid": None, "rows": _empty_rows()}
    L = inst.lattice
    rep = cfg.representation
    grid = build_grid(L, rep)
    attrs["scalars"] = json.dumps(instance_scalars(L, min_energy_per_metre(sc.vehicle)))
    attrs["origin_s"], attrs["origin_t"] = grid.origin_s, grid.origin_t
    attrs["cell_s"], attrs["cell_t"] = grid.cell_s, grid.cell_t
    vfree = inst.free_cost_to_go()
    h_st3, st_start = inst.spatiotemporal()
    h_star5, c_star = inst.oracle()
    attrs["c_star"] = float(c_star)
    attrs["h_st_start"] = float(st_start)
    shape = inst.shape
    budget = SearchOptions(max_expansions=cfg.search_budget, max_seconds=1e9)
    if cfg.mode == "exact":
        keys = []
        for heuristic, anchor, eps in (
            ("dp", "st", 1.0),
            ("st", "st", 1.0),
            ("clamped-oracle", "st", 1.5),
            ("clamped-oracle", "dp", 1.5),
        ):
            inst.plan(heuristic, anchor=anchor, epsilon=eps, options=budget)
            res = inst.last_search
            ok = (res.keys >= 0) & (res.term < 0.0)
            keys.append(res.keys[ok])
        visited = np.unique(np.concatenate(keys)) if keys else np.zeros(0, np.int64)
        if visited.size > cfg.rows_search:
            visited = np.sort(rng.choice(visited, cfg.rows_search, replace=False))
        idx_search = _decode(visited, shape, L.n_j)
        reach = reachable_states(L)
        flat = np.flatnonzero(reach.ravel())
        if flat.size > cfg.rows_uniform:
            flat = np.sort(rng.choice(flat, cfg.rows_uniform, replace=False))
        idx_uniform = np.stack(np.unravel_index(flat, shape), axis=1).astype(np.int64)
        idx = np.concatenate([idx_search, idx_uniform])
        source = np.concatenate(
            [np.full(len(idx_search), SRC_SEARCH), np.full(len(idx_uniform), SRC_UNIFORM)]
        )
        label = None
    else:
        opts = SearchOptions(max_expansions=cfg.paper_budget, max_seconds=1e9)
        inst.plan("dp", options=opts, exhaust=True)
        res = inst.last_search
        attrs["paper_expanded"] = res.counts.expanded
        if res.status == STATUS_BUDGET:  # not exhaustive, labels would be wrong
            attrs["skipped"] = f"exhaustive search exceeded {cfg.paper_budget} expansions"
            return {"attrs": attrs, "grid": grid, "rows": _empty_rows()}
        ids, lab = _paper_labels(res)
        if ids.size > cfg.rows_paper:
            pick = np.sort(rng.choice(ids.size, cfg.rows_paper, replace=False))
            ids, lab = ids[pick], lab[pick]
        idx = _decode(res.keys[ids], shape, L.n_j)
        label = lab
        source = np.where(np.isfinite(lab), SRC_BRANCH, SRC_DEAD)
    i, lane, c, j, k = (idx[:, q] for q in range(5))
    h_star = h_star5[i, lane, c, j, k] if len(idx) else np.zeros(0)
    rows = {
        "i": i,
        "lane": lane,
        "c": c,
        "j": j,
        "k": k,
        "h_dp": vfree[j, k],
        "h_st": h_st3[i, j, k],
        "h_star": h_star,
        "label": h_star if label is None else label,
        "source": source,
    }
    order = np.lexsort((k, j, c, lane, i))
    rows = {name: np.asarray(col)[order] for name, col in rows.items()}
    attrs["rows"] = int(len(order))
    return {"attrs": attrs, "grid": grid, "rows": rows}


def _empty_rows() -> dict[str, np.ndarray]:
    return {name: np.zeros(0, dtype=dt) for name, dt in COLUMNS.items() if name != "scenario"}


# ---------------------------------------------------------------------------------- shards


def shard_content(path: Path) -> str:
    """sha256 of a shard's content: every group's and dataset's name and attributes (name,
    dtype, value) and every dataset's dtype, shape and bytes, in order. Equal content, equal
    digest; the HDF5 container's own bytes are left out, as the library may write
    uninitialised memory into unused parts of a file (HDFGroup/hdf5 issue 3372), so two
    shards of the same content are not always equal byte for byte (CONVENTIONS 41)."""
    import hashlib

    import h5py

    h = hashlib.sha256()

    def add(name: str, obj: Any) -> None:
        h.update(f"{name}\0{type(obj).__name__}\0".encode())
        for key in sorted(obj.attrs):
            value = np.asarray(obj.attrs[key])
            h.update(f"@{key}\0{value.dtype.str}\0".encode())
            h.update(value.tobytes() if value.dtype.kind != "O" else repr(value.tolist()).encode())
        if isinstance(obj, h5py.Dataset):
            data = np.ascontiguousarray(obj[()])
            h.update(f"{data.dtype.str}{data.shape}\0".encode())
            h.update(data.tobytes())

    with h5py.File(path, "r") as f:
        add("/", f)
        f.visititems(add)
    return h.hexdigest()


def shard_path(out: Path, shard: int) -> Path:
    return out / f"shard-{shard:05d}.h5"


def write_shard(cfg: DatasetConfig, out: Path, shard: int) -> dict[str, Any]:
    """Generate and write one shard atomically; returns its manifest entry."""
    import h5py

    records = [scenario_record(cfg, n) for n in cfg.shard_scenarios(shard)]
    path = shard_path(out, shard)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=out)
    from sbomp.scenario import readable_mode

    readable_mode(fd)  # 0666 less the umask, not mkstemp's 0600
    os.close(fd)
    try:
        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs["schema"] = SHARD_SCHEMA
            f.attrs["shard"] = shard
            f.attrs["config_hash"] = cfg.hash()
            f.attrs["representation_hash"] = cfg.representation.hash()
            f.attrs["mode"] = cfg.mode
            scen = f.create_group("scenarios", track_order=True)
            cols: dict[str, list[np.ndarray]] = {name: [] for name in COLUMNS}
            for q, rec in enumerate(records):
                g = scen.create_group(str(q))
                for key, val in rec["attrs"].items():
                    g.attrs[key] = val
                if rec["grid"] is not None:
                    g.create_dataset(
                        "grid",
                        data=rec["grid"].channels,
                        compression="gzip",
                        compression_opts=4,
                        shuffle=True,
                        track_times=False,
                    )
                rows = rec["rows"]
                n_rows = len(rows["i"])
                cols["scenario"].append(np.full(n_rows, q))
                for name in COLUMNS:
                    if name != "scenario":
                        cols[name].append(np.asarray(rows[name]))
            nodes = f.create_group("nodes", track_order=True)
            for name, dt in COLUMNS.items():
                data = np.concatenate(cols[name]).astype(dt) if cols[name] else np.zeros(0, dt)
                nodes.create_dataset(
                    name,
                    data=data,
                    compression="gzip",
                    compression_opts=4,
                    shuffle=True,
                    track_times=False,
                )
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return shard_summary(path)


def shard_summary(path: Path) -> dict[str, Any]:
    """The manifest entry of a written shard (read back from the file)."""
    import h5py

    with h5py.File(path, "r") as f:
        h_star = f["nodes/h_star"][()]
        label = f["nodes/label"][()]
        seeds = [int(g.attrs["seed"]) for g in f["scenarios"].values()]
        skipped = sum(1 for g in f["scenarios"].values() if "skipped" in g.attrs)
        shard = int(f.attrs["shard"])
    return {
        "file": path.name,
        "shard": shard,
        "seeds": seeds,
        "rows": int(label.size),
        "finite": int(np.isfinite(label).sum()),
        "dead_ends": int(np.isinf(label).sum()),
        "exact_dead_ends": int(np.isinf(h_star).sum()),
        "skipped_scenarios": skipped,
    }


def read_shard(path: str | Path) -> dict[str, Any]:
    """A shard as plain arrays: ``{"nodes": {col: array}, "scenarios": [{attrs, grid}]}``."""
    import h5py

    with h5py.File(path, "r") as f:
        nodes = {name: f["nodes"][name][()] for name in f["nodes"]}
        scenarios = []
        for key in sorted(f["scenarios"], key=int):
            g = f["scenarios"][key]
            attrs = {a: _plain(g.attrs[a]) for a in g.attrs}
            grid = None
            if "grid" in g:
                grid = SituationGrid(
                    g["grid"][()],
                    float(attrs["origin_s"]),
                    float(attrs["origin_t"]),
                    float(attrs["cell_s"]),
                    float(attrs["cell_t"]),
                )
            scenarios.append({"attrs": attrs, "grid": grid})
        meta = {a: _plain(f.attrs[a]) for a in f.attrs}
    return {"meta": meta, "nodes": nodes, "scenarios": scenarios}


def _plain(x: Any) -> Any:
    if isinstance(x, bytes):
        return x.decode()
    if isinstance(x, np.generic):
        return x.item()
    return x


# ------------------------------------------------------------------------------ generation


def _worker(args: tuple[dict[str, Any], str, int]) -> dict[str, Any]:
    cfg_d, out, shard = args
    return write_shard(DatasetConfig.from_dict(cfg_d), Path(out), shard)


def _clean_temporaries(out: Path) -> None:
    for p in out.glob(".shard-*.tmp"):
        p.unlink(missing_ok=True)


def _check_manifest(cfg: DatasetConfig, out: Path) -> None:
    path = out / MANIFEST
    if not path.exists():
        return
    from sbomp.scenario import read_json

    old = read_json(path)
    old_cfg = old.get("config", {})
    if old.get("config_hash") != cfg.hash() or old_cfg != cfg.to_dict():
        diff = config_difference(old_cfg, cfg.to_dict())
        detail = ", ".join(
            f"{k!r}: {old_cfg.get(k)!r} there, {cfg.to_dict().get(k)!r} asked" for k in diff
        )
        raise DatasetError(f"out: {out} holds a dataset with another configuration ({detail})")


def write_manifest(
    cfg: DatasetConfig,
    out: Path,
    entries: Iterable[dict[str, Any]],
    *,
    failures: Iterable[dict[str, Any]] = (),
    runs: Iterable[dict[str, Any]] = (),
) -> dict[str, Any]:
    """Write ``manifest.json`` atomically from the shard entries; returns it.

    ``failures``: the shards whose task failed in the last run (shard, seeds, kind, error);
    ``runs``: one entry per generation run (engine, versions, tasks, retries, failures,
    CPU-seconds, wall seconds: the only fields that differ between engines and reruns).
    """
    from sbomp.scenario import write_json_atomic
    from sbomp.sweep import versions

    shards = sorted(entries, key=lambda e: e["shard"])
    done = {e["shard"] for e in shards}
    counts = {
        key: int(sum(e[key] for e in shards))
        for key in ("rows", "finite", "dead_ends", "exact_dead_ends", "skipped_scenarios")
    }
    counts["scenarios"] = int(sum(len(e["seeds"]) for e in shards))
    counts["shards"] = len(shards)
    manifest = {
        "schema": MANIFEST_SCHEMA,
        "config": cfg.to_dict(),
        "config_hash": cfg.hash(),
        "representation_hash": cfg.representation.hash(),
        "versions": versions(),
        "seeds": [cfg.scenario_seed(n) for n in range(cfg.scenarios)],
        "complete": done == set(range(cfg.n_shards)),
        "counts": counts,
        "shards": shards,
        "failures": sorted(failures, key=lambda f: f["shard"]),
        "runs": list(runs),
    }
    write_json_atomic(out / MANIFEST, manifest)
    return manifest


def _existing_shard(cfg: DatasetConfig, path: Path) -> dict[str, Any]:
    """The manifest entry of a shard already on disk (DatasetError when it is foreign)."""
    import h5py

    with h5py.File(path, "r") as f:
        there = f.attrs.get("config_hash")
    there = _plain(there)
    if there != cfg.hash():
        raise DatasetError(
            f"out: {path} belongs to a dataset with configuration {there}, not {cfg.hash()}"
        )
    return shard_summary(path)


class _ManifestPace:
    """When the driver rewrites the manifest during a run: after at least ``every`` seconds
    and ten times the last write's duration (a rewrite costs O(shards), so writing after every
    shard would make a large sweep's driver quadratic). The manifest is a record, not the
    state: a resumed run finds the finished shards on disk, and the run's end writes it."""

    def __init__(self, every: float = 2.0) -> None:
        self.every, self.last, self.cost = every, -math.inf, 0.0

    def due(self) -> bool:
        return time.perf_counter() - self.last >= max(self.every, 10.0 * self.cost)

    def __enter__(self) -> None:
        self.last = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        self.cost = time.perf_counter() - self.last


def generate(
    cfg: DatasetConfig,
    out: str | Path,
    *,
    workers: int = 1,
    engine: Any = None,
    progress: bool = True,
    max_new_shards: int | None = None,
    on_shard: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Generate (or resume) a dataset in ``out``; returns the manifest.

    One task per missing shard, run by ``engine`` (a :class:`sbomp.sweep.EngineConfig`;
    default: ``workers`` local processes). Each task writes its shard atomically under ``out``
    (which every worker must see: :meth:`sbomp.sweep.Sweep.check_shared`), from the shard's own
    seeds, so a retried or resumed task writes the same bytes. Shards already in ``out`` are
    kept (they were written whole); a dataset of another configuration there is refused
    (:class:`DatasetError`). A shard whose task fails is listed in the manifest's
    ``failures`` (with its error) and the others go on; a rerun retries it.
    ``max_new_shards`` stops after that many new shards (as an interruption would).
    """
    from sbomp.sweep import EngineConfig, Sweep, Task

    if engine is None:
        engine = EngineConfig("local", workers=max(1, workers))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_manifest(cfg, out)
    old_runs: list[dict[str, Any]] = []
    if (out / MANIFEST).exists():
        old_runs = list(load_manifest(out).get("runs", []))
    _clean_temporaries(out)
    entries = {}
    for s in range(cfg.n_shards):
        p = shard_path(out, s)
        if p.exists():
            entries[s] = _existing_shard(cfg, p)
    write_manifest(cfg, out, entries.values(), runs=old_runs)
    pending = [s for s in range(cfg.n_shards) if s not in entries]
    if max_new_shards is not None:
        pending = pending[:max_new_shards]
    tasks = [Task(f"shard-{s:05d}", (cfg.to_dict(), str(out), s)) for s in pending]
    failures: list[dict[str, Any]] = []
    sweep = Sweep(
        engine,
        total=cfg.n_shards,
        reused=len(entries),
        label="shards",
        progress=sys.stderr if progress else None,
        pending=len(pending),
    )

    def run_record() -> dict[str, Any]:
        from sbomp.sweep import versions

        rec = {"engine": engine.engine, "address": engine.address, "versions": versions()}
        return {**rec, **sweep.report.to_dict()}

    pace = _ManifestPace()
    try:
        if tasks:
            sweep.check_shared(out)
        for o in sweep.run(_worker, tasks):
            shard = int(o.key.split("-")[1])
            if o.ok:
                entries[shard] = o.value
            else:
                seeds = [cfg.scenario_seed(n) for n in cfg.shard_scenarios(shard)]
                failures.append({"shard": shard, "seeds": seeds, "kind": o.kind, "error": o.error})
            if pace.due():
                with pace:
                    write_manifest(cfg, out, entries.values(), failures=failures, runs=old_runs)
            if on_shard is not None and o.ok:
                on_shard(o.value)
    finally:
        sweep.release()  # the workers stop while the manifest is written
        _clean_temporaries(out)
        manifest = write_manifest(
            cfg, out, entries.values(), failures=failures, runs=[*old_runs, run_record()]
        )
        sweep.close()
    return manifest


# --------------------------------------------------------------------------------- reading


def load_manifest(data: str | Path) -> dict[str, Any]:
    """The manifest of a dataset directory (DatasetError when missing or foreign)."""
    from sbomp.scenario import read_json

    path = Path(data) / MANIFEST
    if not path.exists():
        raise DatasetError(f"data: {data} has no {MANIFEST} (not a dataset directory)")
    m = read_json(path)
    if m.get("schema") != MANIFEST_SCHEMA:
        raise DatasetError(f"data: {path} schema {m.get('schema')!r} is not {MANIFEST_SCHEMA!r}")
    return m  # type: ignore[no-any-return]


def iter_scenarios(data: str | Path) -> Iterator[dict[str, Any]]:
    """Every scenario of a dataset with its rows: ``{"attrs", "grid", "rows": {col: array}}``."""
    m = load_manifest(data)
    for entry in m["shards"]:
        sh = read_shard(Path(data) / entry["file"])
        nodes = sh["nodes"]
        for q, scen in enumerate(sh["scenarios"]):
            sel = nodes["scenario"] == q
            rows = {name: col[sel] for name, col in nodes.items()}
            yield {"attrs": scen["attrs"], "grid": scen["grid"], "rows": rows}


def scenario_scalars(attrs: dict[str, Any]) -> dict[str, float]:
    """The instance scalars stored with a dataset scenario."""
    d = json.loads(attrs["scalars"])
    return {name: d[name] for name in SCALAR_FIELDS}


def label_distance(data: str | Path) -> dict[str, float]:
    """How far a dataset's labels are from the exact h_* on the same rows.

    Returns the row counts, the fraction of rows whose label equals h_* (relative 1e-9), the
    relative excess (label - h_*)/h_* of rows where both are finite (mean, median, 90th
    percentile, max), labels below h_* (must be 0 for paper labels: a branch is a feasible
    path), false dead ends (label inf, h_* finite) and missed dead ends (h_* inf, label finite).
    """
    labels, stars = [], []
    for scen in iter_scenarios(data):
        labels.append(scen["rows"]["label"])
        stars.append(scen["rows"]["h_star"])
    lab = np.concatenate(labels) if labels else np.zeros(0)
    hs = np.concatenate(stars) if stars else np.zeros(0)
    both = np.isfinite(lab) & np.isfinite(hs)
    rel = (lab[both] - hs[both]) / np.maximum(hs[both], 1.0)
    n = max(lab.size, 1)

    def q(x: np.ndarray, p: float) -> float:
        return float(np.quantile(x, p)) if x.size else math.nan

    return {
        "rows": int(lab.size),
        "both_finite": int(both.sum()),
        "equal": float(np.mean(np.abs(rel) <= 1e-9)) if rel.size else math.nan,
        "excess_mean": float(rel.mean()) if rel.size else math.nan,
        "excess_median": q(rel, 0.5),
        "excess_p90": q(rel, 0.9),
        "excess_max": float(rel.max()) if rel.size else math.nan,
        "below_exact": int((rel < -1e-9).sum()),
        "false_dead_ends": float(np.sum(np.isinf(lab) & np.isfinite(hs)) / n),
        "missed_dead_ends": float(np.sum(np.isfinite(lab) & np.isinf(hs)) / n),
        "dead_ends_label": float(np.isinf(lab).sum() / n),
        "dead_ends_exact": float(np.isinf(hs).sum() / n),
    }


__all__ = [
    "DatasetConfig",
    "DatasetError",
    "generate",
    "iter_scenarios",
    "label_distance",
    "load_manifest",
    "read_shard",
    "replace",
    "scenario_record",
    "scenario_scalars",
    "write_manifest",
]
