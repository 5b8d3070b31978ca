"""Training of h_ML: ``sbomp train DATA --out CKPT``.

One short loop per anchor (nanoGPT style; every knob in :class:`TrainConfig`): features from
the stored grids (and the anchors' walks on the stored scenario), a validation split by
scenario, AdamW, a loss on the excess (h_* - h_A) / e_scale (ratio capped at r_max) of the
rows the model is asked about (finite anchor, not certified by a walk) plus binary
cross-entropy on the dead-end logit, early stopping on the validation loss, seeded and
deterministic on the CPU.

The excess loss (L1, or the pinball loss of a quantile other than the median: see
:class:`TrainConfig`) is taken on the estimate the planner uses,
``min(h_A + e_scale max(z, 0), U_min)`` (the walks' upper bound caps it; U_min = inf leaves it
uncapped), plus ``raw_weight`` times the loss of the uncapped estimate (which keeps a gradient
where an over-prediction is cut by the cap). Trained on the uncapped estimate alone, the model
under-predicted where the walk is optimal (h_* = U_min in a third of the rows), and the clamped
field was worse than U_min by itself.

The checkpoint is written twice: ``CKPT`` (torch, ``torch.save`` of tensors and plain data,
loadable with ``weights_only=True``) and its JSON twin ``CKPT`` with suffix ``.json`` (the
exported float64 weights, the representation config and hash, metrics and the support of the
training data), which is what the planner reads, without importing torch.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.learning.dataset import iter_scenarios, load_manifest, scenario_scalars
from sbomp.learning.features import feature_names
from sbomp.learning.representation import (
    FEATURE_VERSION,
    RepresentationConfig,
    build_situation,
)

CHECKPOINT_FORMAT = "sbomp.h_ml/1"


@dataclass(frozen=True)
class TrainConfig:
    """Training knobs: epochs (max), batch_size, lr (Adam), weight_decay, seed, val_fraction
    (share of scenarios held out), patience (epochs without improvement before stopping),
    dead_weight (weight of the dead-end loss), dead_threshold (logit above which the planner
    treats a state as a dead end), threads (torch CPU threads), hidden sizes and
    r_max of the model, raw_weight (weight of the L1 loss of the estimate not capped at the
    walks' bound U_min), quantile_dp / quantile_st (the quantile of h_* each head predicts:
    pinball loss; 0.5 is the median, L1).

    Why 0.9 for h_ST and a negative dead threshold: in A* an under-estimate makes the search
    expand the node, an over-estimate off the optimal path costs nothing (the clamp to the band
    keeps the eps bound either way). Tuned on 200 validation scenarios (seeds from 700 000 000,
    neither training nor benchmark seeds), h_ML[ST] expanded 5-20 % fewer nodes at 0.9 than at
    the median; the h_DP head did better at the median (its band is wide, and over-estimates
    on the optimal path there make the search wander)."""

    epochs: int = 60
    batch_size: int = 2048
    lr: float = 3e-3
    weight_decay: float = 1e-5
    seed: int = 0
    val_fraction: float = 0.15
    patience: int = 8
    dead_weight: float = 0.1
    dead_threshold: float = -1.0
    threads: int = 2
    hidden: tuple[int, int] = (32, 16)
    r_max: float = 3.0
    raw_weight: float = 0.05
    quantile_dp: float = 0.5
    quantile_st: float = 0.9

    def __post_init__(self) -> None:
        for name in ("quantile_dp", "quantile_st"):
            q = getattr(self, name)
            if not 0.0 < q < 1.0:
                raise ValueError(f"{name}: must be in (0, 1), got {q}")
        for name in ("epochs", "batch_size", "patience", "threads"):
            if not getattr(self, name) >= 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "weight_decay", "dead_weight", "raw_weight"):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction: must be in [0, 1), got {self.val_fraction}")


def scenario_context(
    attrs: dict[str, Any], grid: Any, rep: RepresentationConfig, anchor: str
) -> tuple[Any, Any, Any]:
    """(instance, Situation, AnchorContext) of a stored dataset scenario.

    The situation comes from the stored grid; the lattice and the anchor tables (for the
    walks) are rebuilt from the stored scenario JSON.
    """
    from sbomp.learning.features import anchor_context
    from sbomp.model import min_energy_per_metre
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import scenario_from_dict

    sc = scenario_from_dict(json.loads(attrs["scenario"]))
    inst = PlanningInstance(sc)
    S = build_situation(grid, scenario_scalars(attrs), rep)
    h_st = inst.spatiotemporal()[0] if anchor == "st" else None
    A = anchor_context(inst.lattice, inst.free_cost_to_go(), h_st, min_energy_per_metre(sc.vehicle))
    return inst, S, A


#: the per-row arrays of the model's rows (see :func:`load_features`)
FEATURE_KEYS = ("X", "excess", "dead", "scenario", "h_a", "e_scale", "u_min", "h_star")


def scenario_features(
    scen: dict[str, Any], sid: int, rep: RepresentationConfig, r_max: float = 3.0
) -> dict[str, Any] | None:
    """Per anchor, the model rows of one stored scenario (``sid``: its index in the dataset)
    and the number of rows its walks certify: ``{anchor: ({key: array}, certified)}``; None
    for a scenario without a grid or rows."""
    from sbomp.learning.features import EXCESS_CAP, batch_features, feature_names

    rows = scen["rows"]
    if scen["grid"] is None or rows["i"].size == 0:
        return None
    n_f = len(feature_names(rep))
    idx = np.stack([rows[c].astype(np.int64) for c in ("i", "lane", "c", "j", "k")], axis=1)
    idx = np.ascontiguousarray(idx)
    out: dict[str, Any] = {}
    for a in ("dp", "st"):
        inst, S, A = scenario_context(scen["attrs"], scen["grid"], rep, a)
        X, h_a, _h_dp, u_min = batch_features(S, inst.lattice, A, idx, n_f)
        ok = np.isfinite(h_a) & (h_a > 0.0)
        cert = ok & (u_min <= h_a * (1.0 + 1e-9))
        use = ok & ~cert
        label = rows["label"][use]
        dead = ~np.isfinite(label)
        ha = h_a[use]
        excess = np.where(dead, 0.0, np.minimum(label, r_max * ha) - ha) / A.e_scale
        d = {
            "X": X[use],
            "excess": np.clip(excess, 0.0, EXCESS_CAP).astype(np.float32),
            "dead": dead,
            "scenario": np.full(int(use.sum()), sid),
            "h_a": ha,
            "e_scale": np.full(int(use.sum()), A.e_scale),
            "u_min": u_min[use],
            "h_star": label,
        }
        out[a] = (d, int(cert.sum()))
    return out


def load_features(
    data: str | Path, rep: RepresentationConfig, r_max: float = 3.0
) -> dict[str, dict[str, np.ndarray]]:
    """Per anchor, the rows the model is asked about (finite anchor, not certified):
    X float32 [n, F], excess target (h_* - h_A) / e_scale (capped at r_max h_A), dead (bool),
    scenario id, h_A, e_scale, U_min [J]; and ``certified`` counts. The whole dataset in
    memory (:mod:`sbomp.learning.stream` streams it instead)."""
    out: dict[str, dict[str, list[np.ndarray]]] = {
        a: {k: [] for k in FEATURE_KEYS} for a in ("dp", "st")
    }
    n_cert = {"dp": 0, "st": 0}
    for sid, scen in enumerate(iter_scenarios(data)):
        per = scenario_features(scen, sid, rep, r_max)
        if per is None:
            continue
        for a, (d, cert) in per.items():
            n_cert[a] += cert
            for k in FEATURE_KEYS:
                out[a][k].append(d[k])
    res: dict[str, dict[str, np.ndarray]] = {}
    for a, d in out.items():
        if not d["X"]:
            raise ValueError(f"data: {data} has no scenario with rows")
        res[a] = {k: np.concatenate(v) for k, v in d.items()}
        res[a]["certified"] = np.array([n_cert[a]])
        res[a]["n_scenarios"] = np.array([sid + 1])
    return res


def data_support(data: str | Path) -> dict[str, list[float]]:
    """Ranges of the planning settings in a dataset's scenarios (what the model has seen)."""
    keys: dict[str, list[float]] = {
        "dt": [],
        "da": [],
        "lanes": [],
        "lane_change_duration": [],
        "horizon_t": [],
        "horizon_s": [],
        "v_max": [],
        "substeps": [],
    }
    m = load_manifest(data)
    import h5py

    for entry in m["shards"]:
        with h5py.File(Path(data) / entry["file"], "r") as f:
            for g in f["scenarios"].values():
                sc = json.loads(g.attrs["scenario"])
                p = sc["planning"]
                keys["dt"].append(p["dt"])
                keys["da"].append(p["da"])
                keys["lanes"].append(sc["road"]["lanes"])
                keys["lane_change_duration"].append(p["lane_change_steps"] * p["dt"])
                keys["horizon_t"].append(p["horizon_t"])
                keys["horizon_s"].append(p["horizon_s"])
                keys["v_max"].append(sc["vehicle"]["v_max"])
                keys["substeps"].append(p["substeps"])
    return {k: [float(min(v)), float(max(v))] for k, v in keys.items() if v}


def prediction_metrics(
    z: np.ndarray,
    logit: np.ndarray,
    d: dict[str, np.ndarray],
    idx: np.ndarray,
    r_max: float,
    dead_threshold: float,
) -> dict[str, float]:
    """Metrics of predictions on rows ``idx``: MAE of the ratio h/h_A against h_*/h_A (both
    capped at r_max; the estimate capped at U_min as in the planner), the same inside the bands
    eps = 1.1 and 1.5, the fraction of raw predictions below the anchor (z < 0, clamped to it),
    the dead-end accuracy."""
    dead = d["dead"][idx]
    live = ~dead
    h_a = d["h_a"][idx]
    h_hat = np.minimum(h_a + d["e_scale"][idx] * np.maximum(z, 0.0), d["u_min"][idx])
    r_hat = np.minimum(h_hat / h_a, r_max)
    r = np.where(live, np.minimum(d["h_star"][idx] / h_a, r_max), r_max)
    out = {
        "mae_ratio": float(np.mean(np.abs(r_hat[live] - r[live]))) if live.any() else 0.0,
        "below_anchor": float(np.mean(z < 0.0)),
        "dead_accuracy": float(
            np.mean(((logit > dead_threshold) & ~np.isfinite(d["u_min"][idx])) == dead)
        ),
        "dead_fraction": float(np.mean(dead)),
    }
    for eps in (1.1, 1.5):
        rb = np.clip(r_hat, 1.0, eps)
        rb = np.where((logit > dead_threshold) & ~np.isfinite(d["u_min"][idx]), eps, rb)
        out[f"mae_band_{eps:g}"] = float(np.mean(np.abs(rb - np.clip(r, 1.0, eps))))
    return out


class BestWeights:
    """Early stopping: keeps the weights of the best validation loss (a gain of more than 1e-5
    counts) and says when ``patience`` epochs passed without one; plain Python per epoch."""

    def __init__(self, head: Any, patience: int) -> None:
        self.head, self.patience = head, patience
        self.loss, self.epoch = math.inf, 0
        self.state = {k: v.clone() for k, v in head.state_dict().items()}

    def stop_after(self, epoch: int, val_loss: float) -> bool:
        """Record epoch ``epoch``'s validation loss; True when training should stop."""
        if val_loss < self.loss - 1e-5:
            self.loss, self.epoch = val_loss, epoch
            self.state = {k: v.clone() for k, v in self.head.state_dict().items()}
            return False
        return epoch - self.epoch >= self.patience

    def restore(self) -> None:
        self.head.load_state_dict(self.state)


def log_epoch(
    history: list[dict[str, Any]], line: str, epoch: int, train: float, val: float, progress: bool
) -> None:
    """Append the epoch's losses to ``history``; with ``progress``, rewrite the status line."""
    history.append({"epoch": epoch, "train_loss": train, "val_loss": val})
    if progress:
        sys.stderr.write(f"\r{line}: epoch {epoch:3d}  train {train:.4f}  val {val:.4f}")
        sys.stderr.flush()


def _train_head(
    model: Any,
    anchor: str,
    d: dict[str, np.ndarray],
    tr: np.ndarray,
    va: np.ndarray,
    cfg: TrainConfig,
    progress: bool,
) -> dict[str, Any]:
    import torch

    head = model.heads[anchor]
    tau = cfg.quantile_st if anchor == "st" else cfg.quantile_dp
    if len(tr) == 0:  # every row certified (or none): the head keeps predicting the anchor
        return {
            "metrics": {
                "epochs": 0,
                "best_epoch": 0,
                "rows_train": 0,
                "rows_val": int(len(va)),
                "rows_certified": int(d["certified"][0]),
                "seconds": 0.0,
            },
            "history": [],
        }
    X = torch.from_numpy(d["X"])
    y = torch.from_numpy(d["excess"].astype(np.float32))
    dead = torch.from_numpy(d["dead"].astype(np.float32))
    # the walks' cap on the excess (the planner returns min(h_A + e_scale z, U_min))
    cap = torch.from_numpy(((d["u_min"] - d["h_a"]) / d["e_scale"]).astype(np.float32))
    Xtr = X[tr]
    head.mean.copy_(Xtr.mean(0))
    head.std.copy_(Xtr.std(0).clamp_min(1e-3))
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    tr_t = torch.from_numpy(tr)
    va_t = torch.from_numpy(va)

    def loss_of(idx: torch.Tensor) -> torch.Tensor:
        return batch_loss(head, X[idx], y[idx], dead[idx], cap[idx], tau, cfg)

    def val_loss() -> float:
        with torch.no_grad():
            return float(loss_of(va_t)) if len(va) else float("nan")

    best = BestWeights(head, cfg.patience)
    history: list[dict[str, Any]] = []
    epoch = 0
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    t0 = time.perf_counter()
    for epoch in range(1, cfg.epochs + 1):
        perm = tr_t[torch.randperm(len(tr_t), generator=gen)]
        total, n = 0.0, 0
        for b in range(0, len(perm), cfg.batch_size):
            idx = perm[b : b + cfg.batch_size]
            loss = loss_of(idx)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            n += len(idx)
        sched.step()
        vl = val_loss() if len(va) else total / max(n, 1)
        line = f"{anchor} ({time.perf_counter() - t0:5.1f}s)"
        log_epoch(history, line, epoch, total / max(n, 1), vl, progress)
        if best.stop_after(epoch, vl):
            break
    if progress:
        sys.stderr.write("\n")
    best.restore()
    out: dict[str, Any] = {}
    with torch.no_grad():
        for name, idx in (("train", tr_t), ("val", va_t)):
            if len(idx) == 0:
                continue
            z, logit = head(X[idx])
            m = prediction_metrics(
                z.numpy().astype(np.float64),
                logit.numpy().astype(np.float64),
                d,
                idx.numpy(),
                cfg.r_max,
                cfg.dead_threshold,
            )
            out.update({f"{name}_{k}": v for k, v in m.items()})
    out.update(
        {
            "epochs": epoch,
            "best_epoch": best.epoch,
            "rows_train": int(len(tr)),
            "rows_val": int(len(va)),
            "rows_certified": int(d["certified"][0]),
            "seconds": time.perf_counter() - t0,
        }
    )
    return {"metrics": out, "history": history}


def batch_loss(head: Any, X: Any, y: Any, dead: Any, cap: Any, tau: float, cfg: TrainConfig) -> Any:
    """The training loss of a batch (tensors): the pinball loss of the capped estimate (plus
    ``raw_weight`` times that of the uncapped one) over the live rows, plus ``dead_weight``
    times the dead-end cross-entropy over all rows."""
    import torch

    z, logit = head(X)
    live = 1.0 - dead
    raw = torch.relu(z)
    err = pinball(y - torch.minimum(raw, cap), tau)
    err = err + cfg.raw_weight * pinball(y - raw, tau)
    l1 = (err * live).sum() / live.sum().clamp_min(1.0)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logit, dead)
    return l1 + cfg.dead_weight * bce


def pinball(e: Any, tau: float) -> Any:
    """Twice the pinball (quantile) loss of residuals e = y - y_hat: |e| at tau = 0.5; above
    0.5 an under-prediction costs more than an over-prediction (tau / (1 - tau) times)."""
    import torch

    return 2.0 * torch.maximum(tau * e, (tau - 1.0) * e)


#: representation fields that shape the stored grid (the others only shape the features)
GRID_FIELDS = ("cell_s", "cell_t", "behind", "ahead")


def train(
    data: str | Path,
    out: str | Path,
    cfg: TrainConfig | None = None,
    *,
    progress: bool = True,
    representation: RepresentationConfig | None = None,
    stream: bool = False,
    window: int = 8,
) -> dict[str, Any]:
    """Train both anchors' heads on a dataset and write the checkpoint (+ JSON twin).

    ``representation`` overrides the dataset's for the feature-only fields (the grid fields
    :data:`GRID_FIELDS` and the longest look-ahead must be the dataset's). ``stream`` reads
    the dataset shard by shard, ``window`` shards in memory at a time (for datasets larger
    than memory: :mod:`sbomp.learning.stream` says what differs from the in-memory path).
    """
    import torch

    cfg = cfg or TrainConfig()
    manifest = load_manifest(data)
    rep = RepresentationConfig.from_dict(manifest["config"]["representation"])
    if rep.hash() != manifest["representation_hash"]:
        raise ValueError("data: manifest representation hash does not match its config")
    if representation is not None:
        for f in GRID_FIELDS:
            if getattr(representation, f) != getattr(rep, f):
                raise ValueError(
                    f"representation: field {f!r} differs from the dataset's "
                    f"({getattr(representation, f)} vs {getattr(rep, f)})"
                )
        if max(representation.lookahead + representation.lookbehind) != max(
            rep.lookahead + rep.lookbehind
        ):
            raise ValueError("representation: the longest look-ahead differs from the dataset's")
        rep = representation
    if rep.version != FEATURE_VERSION:
        raise ValueError(
            f"data: representation version {rep.version} is not the code's "
            f"{FEATURE_VERSION}; regenerate the dataset"
        )
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    from sbomp.learning.model import HMLNet, ModelConfig

    mcfg = ModelConfig(len(feature_names(rep)), cfg.hidden, cfg.r_max)
    model = HMLNet(mcfg)
    rng = np.random.default_rng(cfg.seed)
    metrics, history = {}, {}
    if stream:
        from sbomp.learning.stream import build_cache, train_head_stream

        if window < 1:
            raise ValueError(f"window: must be >= 1, got {window}")
        shards = build_cache(data, rep, cfg.r_max, progress=progress)
        if any(sum(s.rows for s in shards[a]) == 0 for a in shards):
            raise ValueError(f"data: {data} has no scenario with rows")
        n_scen = int(manifest["counts"]["scenarios"])
        val_scen = rng.permutation(n_scen)[: int(round(cfg.val_fraction * n_scen))]
        for a in ("dp", "st"):
            res = train_head_stream(model, a, shards[a], val_scen, cfg, window, progress)
            metrics[a] = res["metrics"]
            history[a] = res["history"]
    else:
        feats = load_features(data, rep, cfg.r_max)
        n_scen = int(feats["dp"]["n_scenarios"][0])
        val_scen = rng.permutation(n_scen)[: int(round(cfg.val_fraction * n_scen))]
        for a in ("dp", "st"):
            d = feats[a]
            is_val = np.isin(d["scenario"], val_scen)
            res = _train_head(
                model, a, d, np.flatnonzero(~is_val), np.flatnonzero(is_val), cfg, progress
            )
            metrics[a] = res["metrics"]
            history[a] = res["history"]
    support = data_support(data)
    meta: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "representation": rep.to_dict(),
        "representation_hash": rep.hash(),
        "features": feature_names(rep),
        "model": {**mcfg.to_dict(), "dead_threshold": cfg.dead_threshold},
        "train": {**asdict(cfg), "hidden": list(cfg.hidden)},
        "dataset": {
            "config_hash": manifest["config_hash"],
            "counts": manifest["counts"],
            "mode": manifest["config"]["mode"],
            "seed": manifest["config"]["seed"],
        },
        "support": support,
        "metrics": metrics,
    }
    if stream:  # (absent from in-memory checkpoints, which stay as they were)
        meta["train"]["stream_window_shards"] = window
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    weights = model.export()
    json_path = out.with_suffix(".json")
    from sbomp.scenario import write_json_atomic

    write_json_atomic(
        json_path,
        {**meta, "weights": {a: {k: v.tolist() for k, v in w.items()} for a, w in weights.items()}},
    )
    json_path.chmod(0o644)
    tmp = out.with_name(f".{out.name}.tmp")
    torch.save({**meta, "history": history, "state_dict": model.state_dict()}, tmp)
    tmp.replace(out)
    return {"metrics": metrics, "json": str(json_path), "checkpoint": str(out)}
