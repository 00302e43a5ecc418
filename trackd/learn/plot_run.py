"""A run drawn the way the paper's figures are: sensor curves, the applied actions as shading."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trackd.actions import PrimitiveTable
from trackd.errors import InputError
from trackd.learn.dataset import Run
from trackd.records import OBSERVATION_FEATURES

LABELS = {"yaw_rel_deg": "yaw − ref [°]", "pitch_deg": "pitch [°]", "roll_deg": "roll [°]", "distance_cm": "distance [cm]"}


def action_spans(times: np.ndarray, actions: np.ndarray) -> list[tuple[float, float, int]]:
    """(start, end, action) for each stretch of one applied action."""
    spans = []
    start = 0
    for i in range(1, len(actions) + 1):
        if i == len(actions) or actions[i] != actions[start]:
            end = times[i] if i < len(actions) else times[-1]
            spans.append((float(times[start]), float(end), int(actions[start])))
            start = i
    return spans


def plot_run(run: Run, table: PrimitiveTable, out: str | Path) -> None:
    ticks = run.ticks
    if not ticks:
        raise InputError(f"{run.name}: no tick records to plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray([k.t for k in ticks]) - ticks[0].t
    obs = np.asarray([k.obs for k in ticks], dtype=float)
    actions = np.asarray([k.applied for k in ticks])
    present = sorted(set(actions.tolist()))
    cmap = plt.get_cmap("tab10" if len(present) <= 10 else "tab20")
    colour = {a: cmap(i % cmap.N) for i, a in enumerate(present)}
    fig, axes = plt.subplots(len(OBSERVATION_FEATURES), 1, figsize=(11, 7), sharex=True)
    spans = action_spans(t, actions)
    for ax, (k, name) in zip(axes, enumerate(OBSERVATION_FEATURES)):
        for start, end, action in spans:
            ax.axvspan(start, end, color=colour[action], alpha=0.25, lw=0)
        ax.plot(t, obs[:, k], color="black", lw=0.8)
        ax.set_ylabel(LABELS.get(name, name), fontsize=8)
    axes[-1].set_xlabel("time [s]")
    handles = [plt.Rectangle((0, 0), 1, 1, color=colour[a], alpha=0.4) for a in present]
    names = [table.describe(a) if 0 <= a < table.num_classes else str(a) for a in present]
    fig.legend(handles, names, loc="lower center", ncol=min(5, len(present)), fontsize=7)
    fig.suptitle(f"{run.name}: observations and applied actions (shaded)", fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 0.98))
    fig.savefig(out, dpi=100)
    plt.close(fig)
