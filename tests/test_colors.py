"""Figures a person can compare: one colour per action in every figure, a legend of the course's
features, marks with their labels, a run's train and validation curves in one colour, accuracy
axes that start at 0. Asserted on the matplotlib objects the figures are made of."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from matplotlib.colors import to_hex

from trackd.colors import FEATURE_LABELS, ROLE_STYLES, action_colour, action_colours, palette, run_colour
from trackd.model.records import Event, Tick

pytest.importorskip("matplotlib")
import matplotlib.pyplot as plt  # noqa: E402


def ticks(actions, t0=0.0):
    return [Tick(t0 + 0.1 * i, i, "mobility", [0.0, 1.0, 2.0, 50.0], [0.0] * 4, a, a, "policy")
            for i, a in enumerate(actions)]


def legend_colours(legend) -> dict[str, str]:
    return {text.get_text(): to_hex(handle.get_facecolor()) for handle, text in zip(legend.legend_handles,
                                                                                    legend.get_texts())}


def test_every_action_has_one_colour_and_the_paper_actions_differ():
    from trackd.model.actions import PAPER_ACTION_IDS

    colours = action_colours()
    assert len(colours) == 45 and all(c.startswith("#") and len(c) == 7 for c in colours.values())
    assert len({colours[i] for i in PAPER_ACTION_IDS}) == len(PAPER_ACTION_IDS)
    assert palette()["actions"]["5"] == action_colour(5)


def test_log_plot_gives_an_action_the_same_colour_whatever_else_the_run_holds():
    from trackd.log.plot import draw_records

    legends = []
    for actions in ([5] * 10 + [4] * 10, [40] * 5 + [2] * 5 + [5] * 10 + [22] * 3):
        fig, _ = draw_records({}, ticks(actions), title="run")
        (legend,) = [lg for lg in fig.legends if lg.get_title().get_text() == "applied action"]
        legends.append(legend_colours(legend))
        plt.close(fig)
    first, second = legends
    assert first["5:middle/none/forward"] == second["5:middle/none/forward"] == action_colour(5)
    assert second["40:deliver/none/stop"] == action_colour(40)


def test_log_plot_writes_a_marks_label_at_it():
    from trackd.log.plot import draw_records

    records = ticks([5] * 20) + [Event(0.55, "mark", "stair ahead", {}), Event(1.2, "estop", "", {})]
    fig, _ = draw_records({}, records, title="run")
    texts = {t.get_text() for ax in fig.axes for t in ax.texts}
    plt.close(fig)
    assert {"mark: stair ahead", "estop"} <= texts


def _sim_result(course):
    from trackd.sim.lockstep import CourseResult, TracePoint

    trace = [TracePoint(0.1 * i, 0.05 * i, 0.0, 0.0, 0.0, 0.0, 0.0, 5 if i < 20 else 14, "policy", "mobility", False)
             for i in range(40)]
    return CourseResult(course.name, 1, "timeout", "test", 4.0, None, 40, {"policy": 40}, trace)


def test_sim_show_has_a_legend_of_the_course_features_and_draws_the_path_in_the_action_colours():
    from matplotlib.collections import LineCollection

    from trackd.sim.course_files import load_course
    from trackd.sim.show import draw

    course = load_course("test-variants")
    fig = draw(course, _sim_result(course))
    (legend,) = [lg for lg in fig.legends if lg.get_title().get_text() == "course features"]
    labels = {t.get_text() for t in legend.get_texts()}
    kinds = {f.kind for f in course.features}
    assert labels == {FEATURE_LABELS[k] for k in kinds | {"door"} if k in FEATURE_LABELS}
    (path,) = [c for ax in fig.axes for c in ax.collections if isinstance(c, LineCollection)]
    drawn = {to_hex(c) for c in path.get_colors()}
    assert drawn == {action_colour(5), action_colour(14)}
    action_legend = next(ax.get_legend() for ax in fig.axes if ax.get_legend()
                         and ax.get_legend().get_title().get_text() == "applied action")
    assert legend_colours(action_legend)["14:back/none/forward"] == action_colour(14)
    plt.close(fig)


def test_learn_plot_draws_a_runs_train_and_val_in_one_colour_on_an_axis_from_zero():
    from trackd.learn.report import draw_curves

    def history(acc):
        return [{"step": s, "loss": 1.0 / (s + 1), "accuracy": acc} for s in range(0, 100, 5)] + [
            {"step": s, "val_loss": 1.2 / (s + 1), "val_accuracy": acc - 0.02} for s in range(0, 100, 20)]

    fig = draw_curves({"transfer": history(0.93), "scratch": history(0.91)}, baselines={"scratch": 0.6})
    ax_acc = fig.axes[1]
    lines = {line.get_label(): line for line in ax_acc.get_lines()}
    for index, name in enumerate(("transfer", "scratch")):
        train, val = lines[f"{name} train"], lines[f"{name} val"]
        assert to_hex(train.get_color()) == to_hex(val.get_color()) == run_colour(index)
        assert train.get_linestyle() == ROLE_STYLES["train"] and val.get_linestyle() == ROLE_STYLES["val"]
    assert lines["scratch: always the majority class"].get_ydata()[0] == pytest.approx(60.0)
    assert ax_acc.get_ylim() == (0.0, 100.0)  # 91 % and 93 % are not drawn a figure's height apart
    plt.close(fig)


@pytest.fixture
def figures():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reproduction"))
    try:
        import figures

        yield figures
    finally:
        sys.path.pop(0)


def test_reproduction_figures_share_the_colours_and_start_accuracy_at_zero(figures):
    import numpy as np

    from trackd.model.actions import PrimitiveTable

    t = np.arange(30) * 0.1
    obs = np.zeros((30, 4))
    expert = np.array([5] * 15 + [14] * 15)
    policy = np.array([5] * 10 + [2] * 20)
    fig = figures.policy_vs_expert_figure(t, obs, expert, policy, PrimitiveTable.default(), "test")
    legend = fig.legends[0]
    colours = legend_colours(legend)
    assert colours == {PrimitiveTable.default().describe(a): action_colour(a) for a in (2, 5, 14)}
    plt.close(fig)

    curve = [{"step": s, "val_accuracy": 0.8 + s / 1000} for s in range(0, 100, 10)]
    comparison = {"scratch_history": curve, "transfer_history": curve, "target_accuracy": 0.85, "seeds": 2}
    fig = figures.transfer_figure([("slip", comparison), ("stair", comparison)])
    for ax in fig.axes:
        assert ax.get_ylim() == (0.0, 100.0)
        by_label = {line.get_label(): to_hex(line.get_color()) for line in ax.get_lines()}
        assert by_label["from scratch (val)"] == run_colour(0) and by_label["transfer learning (val)"] == run_colour(1)
    plt.close(fig)
