"""Training on datasets larger than memory: ``sbomp train DATA --stream``.

Two passes, each holding a bounded number of shards in memory:

1. **Feature cache.** Per shard and anchor, the model rows of the shard's scenarios (the same
   arrays :func:`sbomp.learning.train.load_features` builds, from
   :func:`sbomp.learning.train.scenario_features`) are written to
   ``DATA/features-<representation hash>-r<r_max>/<anchor>/shard-NNNNN.npz`` (atomically; an
   existing file is reused, so an interrupted cache build resumes and a second training run
   skips the pass). Features are computed once, not per epoch.
2. **Training.** A torch ``IterableDataset`` (:class:`ShardBatches`) read by a ``DataLoader``
   yields the training batches of an epoch: the shards in an order drawn per epoch, ``window``
   shards at a time, the training rows of a window shuffled together. The normalisation
   statistics and the validation loss are accumulated shard by shard; the metrics likewise.

What differs from the in-memory path (``sbomp train`` without ``--stream``, the default and the
path of the shipped checkpoint's documented command), and nothing else: the batches (one global
permutation per epoch there; a per-epoch shard order and a shuffle within windows here), the
normalisation statistics (float32 over the whole tensor there; float64 moments merged per
shard here, equal to ~1e-6 relative) and the summation order of the validation loss. The rows,
features, targets, validation split (by scenario, the same seed), loss, optimiser, schedule,
early stopping and metrics are the same. With one window holding every shard the rows of an
epoch are the in-memory path's, in another order.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.learning.dataset import load_manifest, read_shard
from sbomp.learning.representation import RepresentationConfig
from sbomp.learning.train import FEATURE_KEYS, TrainConfig, scenario_features

ANCHORS = ("dp", "st")


@dataclass(frozen=True)
class CachedShard:
    """One shard's model rows of one anchor on disk: its file, rows and certified rows."""

    path: Path
    rows: int
    certified: int

    def load(self) -> dict[str, np.ndarray]:
        with np.load(self.path) as z:
            return {k: z[k] for k in FEATURE_KEYS}


def cache_dir(data: str | Path, rep: RepresentationConfig, r_max: float) -> Path:
    return Path(data) / f"features-{rep.hash()}-r{r_max:g}"


def _shard_rows(path: Path, first_sid: int, rep: RepresentationConfig, r_max: float) -> Any:
    """Per anchor (arrays, certified) of one dataset shard (its scenarios' ids from
    ``first_sid``), as :func:`load_features` would build them."""
    sh = read_shard(path)
    nodes = sh["nodes"]
    per_anchor: dict[str, dict[str, list[np.ndarray]]] = {
        a: {k: [] for k in FEATURE_KEYS} for a in ANCHORS
    }
    cert = dict.fromkeys(ANCHORS, 0)
    for q, scen in enumerate(sh["scenarios"]):
        sel = nodes["scenario"] == q
        rows = {name: col[sel] for name, col in nodes.items()}
        per = scenario_features({**scen, "rows": rows}, first_sid + q, rep, r_max)
        if per is None:
            continue
        for a, (d, c) in per.items():
            cert[a] += c
            for k in FEATURE_KEYS:
                per_anchor[a][k].append(d[k])
    return per_anchor, cert


def build_cache(
    data: str | Path, rep: RepresentationConfig, r_max: float, *, progress: bool = False
) -> dict[str, list[CachedShard]]:
    """The feature cache of a dataset (built where missing); per anchor its shards in the
    manifest's order. One dataset shard in memory at a time."""
    from sbomp.learning.features import feature_names

    m = load_manifest(data)
    n_f = len(feature_names(rep))
    root = cache_dir(data, rep, r_max)
    for a in ANCHORS:
        (root / a).mkdir(parents=True, exist_ok=True)
    out: dict[str, list[CachedShard]] = {a: [] for a in ANCHORS}
    first_sid = 0
    t0 = time.perf_counter()
    for n, entry in enumerate(m["shards"]):
        name = Path(entry["file"]).stem
        paths = {a: root / a / f"{name}.npz" for a in ANCHORS}
        if not all(p.exists() for p in paths.values()):
            per_anchor, cert = _shard_rows(Path(data) / entry["file"], first_sid, rep, r_max)
            for a in ANCHORS:
                arrays = {
                    k: np.concatenate(v) if v else _empty(k, n_f) for k, v in per_anchor[a].items()
                }
                _save_atomic(paths[a], arrays, cert[a])
        for a in ANCHORS:
            with np.load(paths[a]) as z:
                out[a].append(CachedShard(paths[a], int(z["h_a"].size), int(z["certified"][0])))
        first_sid += len(entry["seeds"])
        if progress:
            sys.stderr.write(
                f"\rfeature cache: {n + 1}/{len(m['shards'])} shards  "
                f"{time.perf_counter() - t0:6.1f} s"
            )
            sys.stderr.flush()
    if progress:
        sys.stderr.write("\n")
    return out


def _empty(key: str, n_features: int) -> np.ndarray:
    """The column ``key`` of a shard without model rows."""
    if key == "X":
        return np.zeros((0, n_features), dtype=np.float32)
    dtypes = {"excess": np.float32, "dead": bool, "scenario": np.int64}
    return np.zeros(0, dtype=dtypes.get(key, np.float64))


def _save_atomic(path: Path, arrays: dict[str, np.ndarray], certified: int) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with open(tmp, "wb") as f:
            payload: dict[str, Any] = {"certified": np.array([certified]), **arrays}
            np.savez(f, **payload)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _split(d: dict[str, np.ndarray], val_scen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    is_val = np.isin(d["scenario"], val_scen)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def _tensors(d: dict[str, np.ndarray], idx: np.ndarray) -> tuple[Any, Any, Any, Any]:
    """(X, y, dead, cap) of rows ``idx`` as the in-memory path builds them."""
    import torch

    X = torch.from_numpy(np.ascontiguousarray(d["X"][idx]))
    y = torch.from_numpy(d["excess"][idx].astype(np.float32))
    dead = torch.from_numpy(d["dead"][idx].astype(np.float32))
    cap = torch.from_numpy(
        ((d["u_min"][idx] - d["h_a"][idx]) / d["e_scale"][idx]).astype(np.float32)
    )
    return X, y, dead, cap


class ShardBatches:
    """The training batches of one epoch over cached shards (a torch ``IterableDataset``;
    :func:`shard_batches` builds the torch subclass). ``window`` shards are held at a time."""

    def __init__(
        self,
        shards: list[CachedShard],
        val_scen: np.ndarray,
        batch_size: int,
        window: int,
        seed: int,
    ) -> None:
        self.shards, self.val_scen = shards, val_scen
        self.batch_size, self.window, self.seed = batch_size, max(1, window), seed
        self.epoch = 0
        self.max_rows_held = 0

    def __iter__(self) -> Iterator[tuple[Any, Any, Any, Any]]:
        import torch

        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(len(self.shards), generator=gen).tolist()
        for w in range(0, len(order), self.window):
            parts = []
            for s in order[w : w + self.window]:
                d = self.shards[s].load()
                tr, _ = _split(d, self.val_scen)
                if len(tr):
                    parts.append(_tensors(d, tr))
            if not parts:
                continue
            X, y, dead, cap = (torch.cat([p[q] for p in parts]) for q in range(4))
            self.max_rows_held = max(self.max_rows_held, len(X))
            perm = torch.randperm(len(X), generator=gen)
            for b in range(0, len(perm), self.batch_size):
                i = perm[b : b + self.batch_size]
                yield X[i], y[i], dead[i], cap[i]


def shard_batches(*args: Any, **kwargs: Any) -> Any:
    """A :class:`ShardBatches` that is also a ``torch.utils.data.IterableDataset``."""
    import torch

    class _Stream(ShardBatches, torch.utils.data.IterableDataset):  # type: ignore[misc]
        pass

    return _Stream(*args, **kwargs)


def normalisation(shards: list[CachedShard], val_scen: np.ndarray) -> tuple[Any, Any, int]:
    """Mean and (unbiased) standard deviation of the training rows' features, float64 moments
    merged shard by shard (Chan et al.); and the training row count."""
    n, mean, m2 = 0, None, None
    for sh in shards:
        d = sh.load()
        tr, _ = _split(d, val_scen)
        if not len(tr):
            continue
        x = d["X"][tr].astype(np.float64)
        nb, mb = len(x), x.mean(0)
        m2b = ((x - mb) ** 2).sum(0)
        if mean is None or m2 is None:
            n, mean, m2 = nb, mb, m2b
            continue
        delta = mb - mean
        tot = n + nb
        mean = mean + delta * nb / tot
        m2 = m2 + m2b + delta**2 * n * nb / tot
        n = tot
    if mean is None or m2 is None:
        return None, None, 0
    std = np.sqrt(m2 / max(n - 1, 1))
    return mean, std, n


def _val_loss(
    head: Any, shards: list[CachedShard], val_scen: np.ndarray, tau: float, cfg: Any
) -> float:
    """The validation loss over every validation row (the same loss as
    :func:`sbomp.learning.train.batch_loss`, accumulated as sums over the shards)."""
    import torch

    from sbomp.learning.train import pinball

    s_err = s_live = s_bce = 0.0
    n = 0
    with torch.no_grad():
        for sh in shards:
            d = sh.load()
            _, va = _split(d, val_scen)
            if not len(va):
                continue
            X, y, dead, cap = _tensors(d, va)
            z, logit = head(X)
            live = 1.0 - dead
            raw = torch.relu(z)
            err = pinball(y - torch.minimum(raw, cap), tau) + cfg.raw_weight * pinball(y - raw, tau)
            s_err += float((err * live).sum())
            s_live += float(live.sum())
            s_bce += float(
                torch.nn.functional.binary_cross_entropy_with_logits(logit, dead, reduction="sum")
            )
            n += len(va)
    if n == 0:
        return math.nan
    return s_err / max(s_live, 1.0) + cfg.dead_weight * s_bce / n


def _stream_metrics(
    head: Any, shards: list[CachedShard], val_scen: np.ndarray, cfg: TrainConfig
) -> dict[str, float]:
    """``train_*`` and ``val_*`` metrics of :func:`~sbomp.learning.train.prediction_metrics`,
    merged over the shards (each a mean weighted by its rows)."""
    import torch

    from sbomp.learning.train import prediction_metrics

    sums: dict[str, float] = {}
    counts: dict[str, float] = {}
    with torch.no_grad():
        for sh in shards:
            d = sh.load()
            for name, idx in zip(("train", "val"), _split(d, val_scen), strict=True):
                if not len(idx):
                    continue
                z, logit = head(torch.from_numpy(np.ascontiguousarray(d["X"][idx])))
                m = prediction_metrics(
                    z.numpy().astype(np.float64),
                    logit.numpy().astype(np.float64),
                    d,
                    idx,
                    cfg.r_max,
                    cfg.dead_threshold,
                )
                live = int((~d["dead"][idx]).sum())
                for k, v in m.items():
                    w = live if k == "mae_ratio" else len(idx)
                    key = f"{name}_{k}"
                    sums[key] = sums.get(key, 0.0) + v * w
                    counts[key] = counts.get(key, 0.0) + w
    return {k: (sums[k] / counts[k] if counts[k] else 0.0) for k in sums}


def train_head_stream(
    model: Any,
    anchor: str,
    shards: list[CachedShard],
    val_scen: np.ndarray,
    cfg: TrainConfig,
    window: int,
    progress: bool,
) -> dict[str, Any]:
    """:func:`sbomp.learning.train._train_head` over a stream of cached shards."""
    import torch

    from sbomp.learning.train import BestWeights, batch_loss, log_epoch

    head = model.heads[anchor]
    tau = cfg.quantile_st if anchor == "st" else cfg.quantile_dp
    certified = sum(s.certified for s in shards)
    mean, std, n_train = normalisation(shards, val_scen)
    n_val = sum(len(_split(s.load(), val_scen)[1]) for s in shards)
    base = {"rows_train": n_train, "rows_val": n_val, "rows_certified": certified}
    if n_train == 0:
        return {"metrics": {"epochs": 0, "best_epoch": 0, **base, "seconds": 0.0}, "history": []}
    head.mean.copy_(torch.from_numpy(mean.astype(np.float32)))
    head.std.copy_(torch.from_numpy(std.astype(np.float32)).clamp_min(1e-3))
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    stream = shard_batches(shards, val_scen, cfg.batch_size, window, cfg.seed)
    loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=0)
    best = BestWeights(head, cfg.patience)
    history: list[dict[str, Any]] = []
    epoch = 0
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    t0 = time.perf_counter()
    for epoch in range(1, cfg.epochs + 1):
        stream.epoch = epoch
        total, n = 0.0, 0
        for X, y, dead, cap in loader:
            loss = batch_loss(head, X, y, dead, cap, tau, cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(X)
            n += len(X)
        sched.step()
        vl = _val_loss(head, shards, val_scen, tau, cfg) if n_val else total / max(n, 1)
        line = f"{anchor} ({time.perf_counter() - t0:5.1f}s, streamed)"
        log_epoch(history, line, epoch, total / max(n, 1), vl, progress)
        if best.stop_after(epoch, vl):
            break
    if progress:
        sys.stderr.write("\n")
    best.restore()
    out: dict[str, Any] = _stream_metrics(head, shards, val_scen, cfg)
    out.update(
        {
            "epochs": epoch,
            "best_epoch": best.epoch,
            **base,
            "seconds": time.perf_counter() - t0,
            "streamed": {"window_shards": window, "max_rows_held": stream.max_rows_held},
        }
    )
    return {"metrics": out, "history": history}
