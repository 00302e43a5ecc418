"""The paper-style figures of docs/results.md.

- the combined mobility demo and the manipulation demo: observations, actions as shading
  (the paper's "Sensor observations and human operator's control actions"), by ``trackd log plot``'s
  :func:`~trackd.log.plot.plot_records`;
- a test course the controllers never saw: the demonstrator's actions against the trained
  mobility controller's, window by window over the same observations (the paper's "Observations
  and network's output actions"), and the closed-loop run of the shipped configuration on it;
- transfer learning vs scratch: validation accuracy against training step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def draw_all(folder: Path, res: dict[str, Any], combined: Any, two: Any, config: Any, shipped: dict[str, Path],
             table: Any, host: Any, test_seed: int, difficulty: float, windows: dict[str, int]) -> dict[str, str]:
    from trackd.learn.dataset import read_run
    from trackd.log.plot import plot_records

    folder.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    run = combined.run
    plot_records(run.header, run.records, folder / "demo-mobility.png", title=run.name, table=table)
    files["demo_mobility"] = "demo-mobility.png"
    manip = read_run(two.of(["manipulation"])[0].path)
    plot_records(manip.header, manip.records, folder / "demo-manipulation.png", title=manip.name, table=table)
    files["demo_manipulation"] = "demo-manipulation.png"
    res["test_course"] = policy_vs_expert(folder / "test-course.png", config, shipped, table, host, test_seed,
                                          difficulty, windows)
    files["test_course"] = "test-course.png"
    curves = [("slip", res["transfer"])] + list((res.get("transfer_by_skill") or {}).get("skills", {}).items())
    transfer_curves(folder / "transfer.png", curves)
    files["transfer"] = "transfer.png"
    return files


def policy_vs_expert(path: Path, config: Any, shipped: dict[str, Path], table: Any, host: Any, seed: int,
                     difficulty: float, windows: dict[str, int]) -> dict[str, Any]:
    """Demonstrator on ``random:seed`` (for reference only, never trained on), the trained
    mobility controller's action on each of its windows, and the shipped configuration's own run."""
    import tempfile

    from trackd.inference.policyfile import load_policy_file
    from trackd.inference.sliding import window_logits
    from trackd.learn.dataset import read_run
    from trackd.sim.generator import random_course
    from trackd_reproduction.record import record_demo, run_policies

    course = random_course(seed, difficulty)
    with tempfile.TemporaryDirectory() as tmp:
        demo = record_demo("test", course, seed, config, windows, Path(tmp), mistakes=0.0, host=host)
        run = read_run(demo.path)
    ticks = [t for t in run.ticks if t.mode == "mobility"]
    pf = load_policy_file(shipped["mobility"])
    m = pf.window
    t0 = run.ticks[0].t
    times, expert, policy, obs = [], [], [], []
    seg: list[Any] = []
    for t in run.ticks:
        if seg and (t.mode != seg[-1].mode or t.tick != seg[-1].tick + 1):
            seg = []
        seg.append(t)
        if t.mode == "mobility" and len(seg) >= m:
            window = np.asarray([k.obs for k in seg[-m:]], dtype=np.float32)[None]
            policy.append(int(np.argmax(window_logits(pf.weights, window)[0])))
            expert.append(t.applied)
            times.append(t.t - t0)
            obs.append(t.obs)
    agree = float(np.mean(np.asarray(policy) == np.asarray(expert))) if policy else 0.0
    closed = run_policies(course, seed, config, host=host)
    _draw_policy_vs_expert(path, np.asarray(times), np.asarray(obs, dtype=float), np.asarray(expert),
                           np.asarray(policy), table, f"{course.name}: demonstrator vs trained mobility controller "
                           f"({100 * agree:.1f}% agree); closed loop: {closed.outcome}")
    return {"course": course.name, "seed": seed, "agreement": agree, "windows": len(policy), "mobility_ticks": len(ticks),
            "closed_loop": closed.summary()}


def _draw_policy_vs_expert(path: Path, t: np.ndarray, obs: np.ndarray, expert: np.ndarray, policy: np.ndarray,
                           table: Any, title: str) -> None:
    import matplotlib.pyplot as plt

    fig = policy_vs_expert_figure(t, obs, expert, policy, table, title)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def policy_vs_expert_figure(t: np.ndarray, obs: np.ndarray, expert: np.ndarray, policy: np.ndarray, table: Any,
                            title: str) -> Any:
    """The figure of :func:`_draw_policy_vs_expert`, not yet saved; actions in the shared colours."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trackd.colors import ACTION_ALPHA, SIGNAL_COLOUR, action_colour
    from trackd.log.plot import OBSERVATION_LABELS as LABELS
    from trackd.log.plot import runs
    from trackd.model.records import OBSERVATION_FEATURES

    present = sorted(set(expert.tolist()) | set(policy.tolist()))
    colour = {a: action_colour(a) for a in present}
    fig, axes = plt.subplots(len(OBSERVATION_FEATURES) + 1, 1, figsize=(11, 8), sharex=True,
                             gridspec_kw={"height_ratios": [1] * len(OBSERVATION_FEATURES) + [0.6]})
    for ax, (k, name) in zip(axes, enumerate(OBSERVATION_FEATURES)):
        for start, end, action in runs(list(t), expert.tolist(), float(t[-1])):
            ax.axvspan(start, end, color=colour[action], alpha=ACTION_ALPHA, lw=0)
        ax.plot(t, obs[:, k], color=SIGNAL_COLOUR, lw=0.8)
        ax.set_ylabel(LABELS.get(name, name), fontsize=8)
    bars = axes[-1]
    for row, actions in ((1, expert), (0, policy)):
        for start, end, action in runs(list(t), actions.tolist(), float(t[-1])):
            bars.axvspan(start, end, ymin=row / 2 + 0.05, ymax=row / 2 + 0.45, color=colour[action], alpha=0.8, lw=0)
    bars.set_yticks([0.25, 0.75], ["policy", "demonstrator"], fontsize=8)
    bars.set_xlabel("time [s]")
    handles = [plt.Rectangle((0, 0), 1, 1, color=colour[a], alpha=0.5) for a in present]
    fig.legend(handles, [table.describe(a) for a in present], loc="upper center", ncol=min(5, len(present)), fontsize=7,
               bbox_to_anchor=(0.5, 0.965))
    fig.suptitle(title, y=0.995, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    return fig


def transfer_curves(path: Path, comparisons: list[tuple[str, dict[str, Any]]]) -> None:
    """One panel per comparison: the mean validation curves of scratch and transfer learning."""
    import matplotlib.pyplot as plt

    fig = transfer_figure(comparisons)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def transfer_figure(comparisons: list[tuple[str, dict[str, Any]]]) -> Any:
    """The figure of :func:`transfer_curves`, not yet saved: scratch and transfer keep one colour
    each in every panel, and the accuracy axis spans 0..100 %."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trackd.colors import BASELINE_COLOUR, ROLE_STYLES, run_colour

    fig, axes = plt.subplots(1, len(comparisons), figsize=(3.6 * len(comparisons), 3.6), sharey=True, squeeze=False)
    for ax, (name, c) in zip(axes[0], comparisons):
        for index, (label, key) in enumerate((("from scratch", "scratch_history"),
                                              ("transfer learning", "transfer_history"))):
            val = [(h["step"], 100 * h["val_accuracy"]) for h in c[key] if h.get("val_accuracy") is not None]
            if val:
                ax.plot([v[0] for v in val], [v[1] for v in val], marker=".", label=f"{label} (val)",
                        color=run_colour(index), linestyle=ROLE_STYLES["val"])
        target = c.get("target_accuracy")
        if target:
            ax.axhline(100 * target, color=BASELINE_COLOUR, ls=":", lw=0.8, label="converged")
        ax.set_ylim(0, 100)
        ax.set(xlabel="training step", title=f"{name} ({c.get('seeds', 1)} seeds)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("mean validation accuracy [%]")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    return fig


#: The transfer study's panels, in the page's order, with their titles.
STUDY_TITLES = {"slip": "new skill: slip", "topples": "topples held out", "pushes": "pushes held out",
                "one-track": "one-track held out", "corrections": "first corrections"}


def study_curves(path: Path, study: dict[str, Any]) -> None:
    """The transfer study (trackd_reproduction.transfer_study): one column per comparison, each
    seed's validation curve thin and the mean thick, scratch and transfer learning in one colour
    each; the two criteria's levels as lines and the step each mean curve first reaches them as
    markers on those lines. The top row spans 0..100 %, the bottom row is the same zoomed in on
    the criteria's levels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trackd.colors import BASELINE_COLOUR, run_colour

    comps = study["comparisons"]
    names = [n for n in STUDY_TITLES if n in comps]
    fig, axes = plt.subplots(2, len(names), figsize=(3.4 * len(names), 6.4), squeeze=False,
                             gridspec_kw={"height_ratios": [1, 1.3]})
    for column, name in enumerate(names):
        c = comps[name]
        levels = [(c["target_accuracy"], (c["steps_scratch"], c["steps_transfer"]), ":",
                   f"within {100 * c['converged_within']:g} pp of scratch's best"),
                  (c["plateau"]["plateau"], (c["plateau"]["steps_scratch"], c["plateau"]["steps_transfer"]), "-.",
                   "scratch's plateau")]
        for row in (0, 1):
            ax = axes[row][column]
            for index, (label, key, mean_key) in enumerate((("from scratch", "scratch_curves", "scratch_history"),
                                                            ("transfer learning", "transfer_curves", "transfer_history"))):
                colour = run_colour(index)
                for seed_curve in c[key]:
                    ax.plot([h["step"] for h in seed_curve], [100 * h["val_accuracy"] for h in seed_curve],
                            color=colour, lw=0.6, alpha=0.35)
                mean = c[mean_key]
                ax.plot([h["step"] for h in mean], [100 * h["val_accuracy"] for h in mean], color=colour, lw=1.8,
                        label=f"{label} (mean of {len(c[key])} seeds)")
            for level, steps, style, label in levels:
                if level is None:
                    continue
                ax.axhline(100 * level, color=BASELINE_COLOUR, ls=style, lw=0.9, label=label)
                for index, step in enumerate(steps):
                    if step is not None:
                        ax.plot([step], [100 * level], marker="o", ms=5, color=run_colour(index), mec="black", mew=0.5)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_ylim(0, 100)
                ax.set_title(STUDY_TITLES[name])
            else:
                top = max(level[0] for level in levels if level[0] is not None)
                ax.set_ylim(max(0, 100 * top - 8), min(100, 100 * top + 3))
                ax.set_xlabel("training step")
    axes[0][0].set_ylabel("validation accuracy [%]")
    axes[1][0].set_ylabel("zoomed [%]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    model = study["model"]
    fig.suptitle(f"transfer learning vs scratch at {model['hidden']} hidden units × {model['layers']} layers "
                 f"({study['settings']['steps']} steps, seeds {', '.join(map(str, study['settings']['seeds']))})",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
