"""Plots of a plan: per lane the s-t diagram (other vehicles' occupied bands, red phases, the
plan), and v(t). Matplotlib with the Agg backend; files are written atomically."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.plan import Plan
from sbomp.prediction import positions
from sbomp.scenario import Scenario


def _light_blocked(tl: Any, t: np.ndarray) -> np.ndarray:
    """True where light ``tl`` may not be crossed at absolute times ``t`` [s]."""
    blocked = np.zeros(t.shape, dtype=bool)
    if tl.cyclic:
        blocked |= ((t + tl.offset) % tl.cycle) >= tl.green
    for a, b in tl.closed:
        blocked |= (t >= a) & (t <= b)
    return blocked


def plot_plan(
    sc: Scenario,
    plan: Plan | None,
    path: str | Path,
    *,
    overlay: Plan | None = None,
    overlay_label: str = "OCP reference",
) -> None:
    """Write the s-t diagrams (one panel per lane, top = leftmost lane) and v(t) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = sc.ego.t
    t_end = t0 + sc.planning.horizon_t
    times = np.linspace(t0, t_end, 241)
    n = sc.road.lanes
    fig, axes = plt.subplots(
        n + 1,
        1,
        figsize=(7.5, 2.2 * (n + 1)),
        sharex=True,
        gridspec_kw={"height_ratios": [2] * n + [1.3]},
    )
    s_lo = sc.ego.s - 20.0
    s_hi = sc.ego.s + sc.planning.horizon_s + 20.0
    for row, lane in enumerate(range(n - 1, -1, -1)):
        ax = axes[row]
        for o in sc.others:
            s, mask = positions(o, times, t0)
            inside = (mask >> lane) & 1 == 1
            lo = np.where(inside, s - o.length, np.nan)
            hi = np.where(inside, s, np.nan)
            ax.fill_between(times, lo, hi, color="tab:gray", alpha=0.6, lw=0)
            if inside.any():
                k = int(np.argmax(inside))
                ax.text(times[k], hi[k], o.id, fontsize=6, color="dimgray")
        for tl in sc.traffic_lights:
            blocked = _light_blocked(tl, times)
            ax.plot(times, np.where(blocked, tl.s, np.nan), color="tab:red", lw=3)
            ax.plot(times, np.where(blocked, np.nan, tl.s), color="tab:green", lw=1)
        for z in sc.road.no_lane_change:
            if lane in z.lanes:
                ax.axhspan(z.start, z.end, color="tab:orange", alpha=0.08)
        for lim in sc.road.speed_limits:
            if lane in lim.lanes:
                ax.axhspan(lim.start, lim.end, color="tab:purple", alpha=0.06)
        ax.axhline(sc.ego.s + sc.planning.horizon_s, color="k", ls=":", lw=0.8)
        for p, style, label in ((plan, "-", "plan"), (overlay, "--", overlay_label)):
            if p is None or not p.states:
                continue
            t = np.array([x.t for x in p.states])
            s = np.array([x.s for x in p.states])
            on = np.array([lane in (x.lane, x.to_lane) for x in p.states])
            ax.plot(t, np.where(on, s, np.nan), style, color="tab:blue", lw=1.8, label=label)
            ax.plot(t, np.where(on, s, np.nan), ".", color="tab:blue", ms=3)
        ax.set_ylim(s_lo, s_hi)
        ax.set_ylabel(f"lane {lane}\ns [m]")
    title = sc.name
    if plan is not None:
        title += f": {plan.status}"
        if plan.states:
            title += f", {plan.cost / 1e3:.2f} kJ"
    axes[0].set_title(title)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(fontsize=7, loc="upper left")
    ax = axes[-1]
    for p, style, label in ((plan, "-", "plan"), (overlay, "--", overlay_label)):
        if p is None or not p.states:
            continue
        ax.plot(
            [x.t for x in p.states], [x.v for x in p.states], style, color="tab:blue", label=label
        )
    ax.set_ylabel("v [m/s]")
    ax.set_xlabel("t [s]")
    ax.set_xlim(t0, t_end)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=path.suffix or ".png", dir=path.parent)
    from sbomp.scenario import readable_mode

    readable_mode(fd)  # 0666 less the umask, not mkstemp's 0600
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
