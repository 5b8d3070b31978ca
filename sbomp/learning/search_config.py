"""The learned search's configuration: one frozen, validated object (issue 33, item 3).

:class:`LearnedSearchConfig` holds everything that steers an h_ML plan: the anchor, epsilon,
the checkpoint, the selection policy and every stage with its budget. It is validated once, on
construction (a ValueError naming the field and its rule), and passed as one object from the
CLI through the planner (:meth:`sbomp.planner.PlanningInstance.plan`'s ``learned``) to
:func:`sbomp.learning.heuristic.plan_with_learned_heuristic`.

The per-anchor presets are data, stored next to the checkpoint they were tuned for: for
``<dir>/<name>.json`` (or ``.pt``) the file ``<dir>/<name>_search.json`` when it exists, else
the shipped ``sbomp/data/h_ml_search.json`` (format ``sbomp.h_ml_search/1``; CONVENTIONS 46).
This module imports no numba code: the CLI builds a config cheaply.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

PRESETS_FORMAT = "sbomp.h_ml_search/1"
DATA = Path(__file__).resolve().parents[1] / "data"
DEFAULT_PRESETS = DATA / "h_ml_search.json"
ANCHORS = ("dp", "st")
#: selection policies of the learned search: ``astar`` (A* ordered by h_ML, ended by the goal
#: alone) and ``focal`` (the incumbent rule with cleanup expansions, CONVENTIONS 20)
POLICIES = ("astar", "focal")


class PresetError(ValueError):
    """A presets file that cannot be used (the message names the file and the field)."""


@dataclass(frozen=True)
class AnchorPreset:
    """The tuned stages of one anchor (CONVENTIONS 20-26): the ``cleanup`` share, the learned
    ``rollout`` and its budget (expanded states per step of the horizon) and the walk
    probes' ``probe_every``."""

    cleanup: float
    rollout: bool
    rollout_budget_per_step: int
    probe_every: int


@dataclass(frozen=True)
class LearnedSearchConfig:
    """Every setting of one h_ML plan (see :func:`preset` for the tuned defaults).

    ``policy``: ``focal`` (default: the incumbent rule) or ``astar``; ``certify_start``: try
    the start certificate first (CONVENTIONS 19); ``cleanup`` share in [0, 1] of the focal policy
    (CONVENTIONS 20); ``rollout`` and its budget
    ``rollout_budget`` [expanded states] (CONVENTIONS 23);
    ``probe_every`` m of the walk probes (0: none; CONVENTIONS 26); ``dense``: evaluate the
    field on every reachable state first (tests and benchmarks)."""

    anchor: str = "st"
    epsilon: float = 1.1
    checkpoint: str | None = None
    policy: str = "focal"
    certify_start: bool = True
    cleanup: float = 0.0
    rollout: bool = False
    rollout_budget: int = 0
    probe_every: int = 0
    dense: bool = False

    def __post_init__(self) -> None:
        _check(self.anchor in ANCHORS, "anchor", f"unknown {self.anchor!r} (one of dp, st)")
        _check(_number(self.epsilon) and self.epsilon >= 1.0, "epsilon", "must be >= 1", self)
        _check(self.policy in POLICIES, "policy", f"unknown {self.policy!r} (one of astar, focal)")
        _check(_in(self.cleanup, 0.0, 1.0), "cleanup", "must lie in [0, 1]", self)
        for name in ("probe_every", "rollout_budget"):
            value = getattr(self, name)
            _check(_count(value), name, "must be an integer >= 0", self)
        for name in ("certify_start", "rollout", "dense"):
            _check(isinstance(getattr(self, name), bool), name, "must be true or false", self)

    @property
    def incumbent(self) -> bool:
        """Whether the incumbent rule ends the search (the focal policy)."""
        return self.policy == "focal"

    @property
    def label(self) -> str:
        """The plan's heuristic name."""
        return f"ml-{self.anchor}"


def _check(ok: bool, field: str, rule: str, cfg: Any = None, attr: str | None = None) -> None:
    if not ok:
        got = f", got {getattr(cfg, attr or field)!r}" if cfg is not None else ""
        raise ValueError(f"{field}: {rule}{got}")


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and not math.isnan(x)


def _in(x: Any, lo: float, hi: float) -> bool:
    return _number(x) and lo <= x <= hi


def _count(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


#: the fields a caller may override, with the preset's name where it differs
OVERRIDES = {f.name for f in dataclasses.fields(LearnedSearchConfig)} | {"incumbent"}


def preset(
    anchor: str = "st", epsilon: float = 1.1, checkpoint: str | None = None, **overrides: Any
) -> LearnedSearchConfig:
    """The config of the checkpoint's presets for ``anchor`` and ``epsilon``, with
    ``overrides`` (a field of :class:`LearnedSearchConfig`; ``incumbent`` False is policy
    ``astar``; None: the preset) applied and validated."""
    unknown = sorted(set(overrides) - OVERRIDES)
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown option of the learned search")
    if anchor not in ANCHORS:
        raise ValueError(f"anchor: unknown {anchor!r} (one of dp, st)")
    if not (_number(epsilon) and epsilon >= 1.0):
        raise ValueError(f"epsilon: must be >= 1, got {epsilon}")
    p = presets_for(checkpoint)[anchor]
    values: dict[str, Any] = {
        "anchor": anchor,
        "epsilon": float(epsilon),
        "checkpoint": checkpoint,
        "cleanup": float(p.cleanup),
        "rollout": p.rollout,
        "probe_every": p.probe_every,
    }
    given = {k: v for k, v in overrides.items() if v is not None}
    if "incumbent" in given:
        values["policy"] = "focal" if given.pop("incumbent") else "astar"
    if "cleanup" in given and _number(given["cleanup"]):
        given["cleanup"] = float(given["cleanup"])
    values.update(given)
    if "rollout_budget" not in given:
        values["rollout_budget"] = 0  # resolved per instance: see rollout_budget()
    cfg = LearnedSearchConfig(**values)
    return cfg


def rollout_budget(cfg: LearnedSearchConfig, horizon_steps: int) -> int:
    """The rollout's budget [expanded states] of a config on an instance of ``horizon_steps``
    steps: the config's own, else the preset's per step times the steps."""
    if cfg.rollout_budget > 0:
        return cfg.rollout_budget
    return presets_for(cfg.checkpoint)[cfg.anchor].rollout_budget_per_step * int(horizon_steps)


def resolve(config: Any = None, **settings: Any) -> LearnedSearchConfig:
    """The config of a plan: ``config`` itself (a :class:`LearnedSearchConfig`; ``settings``
    may only repeat its ``anchor``, ``epsilon`` and ``checkpoint``), or :func:`preset` of
    ``settings`` with ``config``'s entries (a mapping; None: none) as further overrides."""
    if isinstance(config, LearnedSearchConfig):
        for name, want in settings.items():
            if name not in ("anchor", "epsilon", "checkpoint"):
                raise ValueError(f"{name}: set it in the learned search's config")
            if getattr(config, name) != want:
                raise ValueError(
                    f"{name}: the learned search's config has {getattr(config, name)!r}, "
                    f"the plan asks for {want!r}"
                )
        return config
    if config is not None and not isinstance(config, dict):
        raise ValueError(f"learned: a LearnedSearchConfig or a mapping required, got {config!r}")
    return preset(**{**settings, **(config or {})})


def presets_path(checkpoint: str | None) -> Path:
    """The presets file of a checkpoint (see the module docstring)."""
    if checkpoint is None:
        return DEFAULT_PRESETS
    p = Path(checkpoint)
    own = p.with_name(p.stem + "_search.json")
    return own if own.exists() else DEFAULT_PRESETS


def presets_for(checkpoint: str | None) -> dict[str, AnchorPreset]:
    """The per-anchor presets of a checkpoint, read and validated once per file."""
    return load_presets(str(presets_path(checkpoint)))


@lru_cache(maxsize=8)
def load_presets(path: str) -> dict[str, AnchorPreset]:
    """Read and validate a presets file (:class:`PresetError` naming the file and field)."""
    try:
        raw = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise PresetError(f"presets {path}: unreadable ({e})") from None
    if not isinstance(raw, dict) or raw.get("format") != PRESETS_FORMAT:
        raise PresetError(f"presets {path}: field 'format' must be {PRESETS_FORMAT!r}")
    anchors = raw.get("anchors")
    if not isinstance(anchors, dict) or set(anchors) != set(ANCHORS):
        raise PresetError(f"presets {path}: field 'anchors' must hold dp and st")
    return {a: _anchor_preset(path, a, anchors[a]) for a in ANCHORS}


def _anchor_preset(path: str, anchor: str, d: Any) -> AnchorPreset:
    names = [f.name for f in dataclasses.fields(AnchorPreset)]
    where = f"presets {path}: field 'anchors.{anchor}"
    if not isinstance(d, dict) or sorted(d) != sorted(names):
        raise PresetError(f"{where}' must hold exactly {', '.join(names)}")
    per_step = d["rollout_budget_per_step"]
    if not (_count(per_step) and per_step >= 1):
        raise PresetError(f"{where}.rollout_budget_per_step' must be an integer >= 1")
    p = AnchorPreset(**d)
    try:  # the stages' own rules, checked once
        LearnedSearchConfig(
            anchor=anchor,
            cleanup=p.cleanup,
            rollout=p.rollout,
            probe_every=p.probe_every,
        )
    except ValueError as e:
        raise PresetError(f"{where}.{e}") from None
    return p
