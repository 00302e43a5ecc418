"""Pictures of a course and a run: side view (terrain profile, the robot's height and pitch) and
top view (corridor, obstacles, trajectory with heading), written to PNG with matplotlib.

matplotlib is imported inside :func:`render` only (with the Agg backend), so importing this
module costs nothing and needs no display.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from trackd.colors import (
    ACTION_ALPHA,
    FEATURE_COLOURS,
    FEATURE_LABELS,
    HEADING_COLOUR,
    PATH_COLOUR,
    PITCH_COLOUR,
    action_colour,
)
from trackd.sim.course import Course, build_blocks, stair_end_m
from trackd.sim.lockstep import CourseResult


def terrain_profile(course: Course, y: float = 0.0, step_m: float = 0.005) -> tuple[list[float], list[float]]:
    """Terrain height (cm) along the corridor at lateral position ``y``."""
    xs, zs = [], []
    n = int(course.length_m / step_m) + 1
    for i in range(n):
        x = i * step_m
        h = 0.0
        for b in course.blocks:
            if b.xmin <= x <= b.xmax and b.height > h and b.contains(x, y):
                h = b.height
        xs.append(x)
        zs.append(h * 100)
    return xs, zs


def render(course: Course, result: CourseResult | None, path: str | Path, *, title: str | None = None) -> Path:
    fig = draw(course, result, title=title)
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw(course: Course, result: CourseResult | None, *, title: str | None = None) -> Any:
    """The figure of :func:`render`, not yet saved."""
    try:
        import matplotlib
    except ImportError:
        from trackd.errors import TrackdError

        raise TrackdError("drawing needs matplotlib: pip install 'trackd[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Polygon, Rectangle

    fig, (side, top) = plt.subplots(2, 1, figsize=(13, 7.5), sharex=True,
                                    gridspec_kw={"height_ratios": [1.1, 1.0]})
    # -- side view ----------------------------------------------------------------------------
    for y, style, label in ((0.09, "-", "terrain under left track"), (-0.09, "--", "terrain under right track")):
        xs, zs = terrain_profile(course, y)
        side.plot(xs, zs, style, color="0.35", lw=1.2, label=label)
    side.fill_between(*terrain_profile(course, 0.0), color="0.85", step=None)
    side.axvline(course.wall_x, color="k", lw=3)
    side.text(course.wall_x, 1, " door", va="bottom", ha="right", rotation=90)
    side.set_ylabel("height [cm]")
    side.set_ylim(-2, max(25.0, max(terrain_profile(course)[1]) + 8))
    if result is not None and result.trace:
        xs = [p.x for p in result.trace]
        side.plot(xs, [p.z * 100 for p in result.trace], color=PATH_COLOUR, lw=1.5, label="robot height")
        pitch_ax = side.twinx()
        pitch_ax.plot(xs, [p.pitch_deg for p in result.trace], color=PITCH_COLOUR, lw=1.0, alpha=0.8)
        pitch_ax.set_ylabel("pitch [deg]", color=PITCH_COLOUR)
        pitch_ax.set_ylim(-40, 40)
        pitch_ax.axhline(0, color=PITCH_COLOUR, lw=0.5, alpha=0.4)
    for f in course.features:
        if f.kind in ("push", "topple"):
            colour = FEATURE_COLOURS[f.kind]
            side.axvline(f.x_m, color=colour, lw=1, ls=":")
            label = f"{f.kind} {f.side if f.kind == 'topple' else ''} {f.turn_deg:+.0f}°"
            side.text(f.x_m, side.get_ylim()[1] * 0.92, label, color=colour, fontsize=7, rotation=90, va="top")
    side.legend(loc="upper left", fontsize=7)
    # One legend of what the course holds, in the colours both views draw it with.
    kinds = [k for k in FEATURE_COLOURS if k == "door" or any(f.kind == k for f in course.features)]
    fig.legend(handles=[Patch(color=FEATURE_COLOURS[k], alpha=0.6, label=FEATURE_LABELS[k]) for k in kinds],
               title="course features", loc="upper center", bbox_to_anchor=(0.5, 0.965), fontsize=7,
               title_fontsize=7, ncol=len(kinds))
    # -- top view -----------------------------------------------------------------------------
    half = course.corridor_width_m / 2
    top.add_patch(Rectangle((0, -half), course.length_m, 2 * half, fill=False, ec="k", lw=1))
    for f in course.features:
        if f.kind == "slip":
            top.add_patch(Rectangle((f.x_m, -half), f.length_m, 2 * half, color=FEATURE_COLOURS["slip"], alpha=0.15))
        elif f.kind == "stair":
            top.add_patch(Rectangle((f.x_m, -half), stair_end_m(f) - f.x_m, 2 * half, color=FEATURE_COLOURS["stair"],
                                    alpha=0.12))
        elif f.kind in ("push", "topple"):
            top.axvline(f.x_m, color=FEATURE_COLOURS[f.kind], lw=1, ls=":")
    for f in course.features:  # each feature's own blocks, so that an obstacle has its kind's colour
        for b in build_blocks((f,), course.corridor_width_m):
            corners = []
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                u, v = du * b.length / 2, dv * min(b.width, 2 * half) / 2
                corners.append((b.cx + u * b.cos - v * b.sin, b.cy + u * b.sin + v * b.cos))
            shade = min(0.9, 0.25 + b.height * 6)
            top.add_patch(Polygon(corners, closed=True, color=FEATURE_COLOURS.get(f.kind, "0.5"), alpha=shade, lw=0))
    top.plot([course.wall_x] * 2, [-half, half], color=FEATURE_COLOURS["door"], lw=4)
    if result is not None and result.trace:
        _trajectory(top, result)
    top.set_ylim(-half - 0.05, half + 0.05)
    top.set_xlim(0, course.length_m + 0.2)
    top.set_ylabel("y [m] (left +)")
    top.set_xlabel("x along the corridor [m]")
    heading = title or f"course {course.name}"
    if result is not None:
        heading += f" — seed {result.seed}: {result.outcome} at {result.time_s:.1f} s ({result.reason})"
    fig.suptitle(heading, fontsize=10, y=0.995)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    return fig


def _trajectory(ax: Any, result: CourseResult) -> None:
    xs = [p.x for p in result.trace]
    ys = [p.y for p in result.trace]
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Patch

    ax.plot(xs, ys, color=PATH_COLOUR, lw=0.6, alpha=0.5)
    # The path coloured by the applied action, in the colours of `trackd log plot`.
    segments = [[(a.x, a.y), (b.x, b.y)] for a, b in zip(result.trace, result.trace[1:])]
    ax.add_collection(LineCollection(segments, colors=[action_colour(p.applied) for p in result.trace[:-1]],
                                     linewidths=3.0, alpha=min(1.0, 2.5 * ACTION_ALPHA)))
    every = max(1, len(result.trace) // 60)
    for p in result.trace[::every]:
        dx, dy = math.cos(math.radians(p.yaw_deg)) * 0.12, math.sin(math.radians(p.yaw_deg)) * 0.12
        ax.arrow(p.x, p.y, dx, dy, head_width=0.025, head_length=0.03, color=HEADING_COLOUR, alpha=0.7, lw=0.6)
    toppled = [p for p in result.trace if p.toppled]
    if toppled:
        ax.scatter([p.x for p in toppled], [p.y for p in toppled], color="tab:red", s=10, zorder=3, label="lying on its side")
    end = result.trace[-1]
    ax.scatter([end.x], [end.y], marker="x", color="k", zorder=4, label=f"end: {result.outcome}")
    handles = ax.get_legend_handles_labels()[0]
    handles += [Patch(color=action_colour(a), label=_action_name(result, a))
                for a in sorted({p.applied for p in result.trace})]
    ax.legend(handles=handles, loc="upper left", fontsize=7, ncol=5, title="applied action", title_fontsize=7)


def _action_name(result: CourseResult, ident: int) -> str:
    from trackd.model.actions import PrimitiveTable

    try:
        return PrimitiveTable.default().describe(ident)
    except ValueError:
        return str(ident)
