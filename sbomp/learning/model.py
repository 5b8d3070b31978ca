"""The h_ML model: per anchor, a small MLP from node features to (excess, dead-end logit).

For an anchor h_A in {h_DP, h_ST} the network's first output z predicts the excess of the
optimal cost-to-horizon over the anchor, h_* - h_A, in units of ``e_scale`` (the energy of 10 m
at the lowest energy per metre; targets capped at ratio h_*/h_A = r_max): the estimate is
``h_A + e_scale * max(z, 0)``, i.e. the ratio r = h_*/h_A >= 1. A negative z is a prediction
below the anchor, clamped to it (the training metric counts them). The second output is a logit
for h_* = inf (inevitable collision). The planner caps the estimate at the walks' upper bound
and clamps it to [h_A, eps * h_A]. It is trained as a quantile of the excess (the median for
h_DP, the 0.9 quantile for h_ST; :class:`sbomp.learning.train.TrainConfig`), on the estimate
capped at the walks' bound, as the planner uses it.

Features are standardised inside the model (mean/std buffers), so the exported weights
(:meth:`HMLNet.export`) take raw features: the first layer has the standardisation folded in.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

ANCHORS = ("dp", "st")


@dataclass(frozen=True)
class ModelConfig:
    """n_features inputs; two hidden layers of ``hidden`` units (ReLU); r_max the ratio cap."""

    n_features: int
    hidden: tuple[int, int] = (32, 16)
    r_max: float = 3.0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        h = tuple(int(x) for x in d["hidden"])
        return cls(int(d["n_features"]), (h[0], h[1]), float(d["r_max"]))


class HeadMLP(nn.Module):
    """One anchor's network: standardise, two hidden ReLU layers, (excess z, dead logit)."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        h1, h2 = cfg.hidden
        self.register_buffer("mean", torch.zeros(cfg.n_features))
        self.register_buffer("std", torch.ones(cfg.n_features))
        self.net = nn.Sequential(
            nn.Linear(cfg.n_features, h1),
            nn.ReLU(),
            nn.Linear(h1, h2),
            nn.ReLU(),
            nn.Linear(h2, 2),
        )
        with torch.no_grad():  # start near the anchor, not dead
            last = self.net[-1]
            assert isinstance(last, nn.Linear)
            last.bias.copy_(torch.tensor([0.0, -2.0]))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net((x - self.mean) / self.std)
        return out[:, 0], out[:, 1]

    def export(self) -> dict[str, np.ndarray]:
        """float64 weights for raw features: W1 (h1, F), b1, W2 (h2, h1), b2, W3 (2, h2), b3;
        outputs (z, dead logit)."""
        lin = [m for m in self.net if isinstance(m, nn.Linear)]
        w1 = lin[0].weight.detach().double().numpy() / self.std.double().numpy()[None, :]
        b1 = lin[0].bias.detach().double().numpy() - w1 @ self.mean.double().numpy()
        return {
            "W1": np.ascontiguousarray(w1),
            "b1": b1,
            "W2": np.ascontiguousarray(lin[1].weight.detach().double().numpy()),
            "b2": lin[1].bias.detach().double().numpy(),
            "W3": np.ascontiguousarray(lin[2].weight.detach().double().numpy()),
            "b3": lin[2].bias.detach().double().numpy(),
        }


class HMLNet(nn.Module):
    """Both anchors' networks."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.heads = nn.ModuleDict({a: HeadMLP(cfg) for a in ANCHORS})

    def forward(self, x: torch.Tensor, anchor: str) -> tuple[torch.Tensor, torch.Tensor]:
        head = self.heads[anchor]
        assert isinstance(head, HeadMLP)
        return head(x)  # type: ignore[no-any-return]

    def export(self) -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for a in ANCHORS:
            head = self.heads[a]
            assert isinstance(head, HeadMLP)
            out[a] = head.export()
        return out
