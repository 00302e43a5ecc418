"""The one palette of every trackd figure: an action, a course feature or a curve's role has the
same colour in ``trackd log plot``, ``sim show``, ``learn plot``, the reproduction's figures and
the run viewer (``trackd log view``), so two figures can be compared side by side.

Colours are ``#rrggbb`` strings (matplotlib and the browser both take them) and never depend on
which actions a figure happens to show: action 5 is the same blue in a run that also uses 40 as
in one that does not.
"""

from __future__ import annotations

from trackd.model.actions import CLASSES_PER_PRIMITIVE

#: The actions of the paper's table, and the few others the demos use, chosen to stay apart.
_ACTION_COLOURS: dict[int, str] = {
    4: "#9e9e9e",   # idle: grey, the state a demo may be cut at
    5: "#1f77b4",   # forward
    3: "#17becf",   # back
    1: "#2ca02c",   # turn left in place
    7: "#98df8a",   # turn right in place
    2: "#bcbd22",   # forward, steering left
    8: "#8c564b",   # forward, steering right
    13: "#c5b0d5",  # arm back, stopped
    14: "#9467bd",  # arm back, forward
    22: "#d62728",  # recover left
    31: "#ff7f0e",  # recover right
    40: "#e377c2",  # deliver
}
#: Any other action: a stable colour by its ID (never by the order of a figure's actions).
_SPARE = ("#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#31a354", "#756bb1",
          "#636363", "#e6550d", "#fd8d3c", "#6baed6", "#74c476", "#9e9ac8", "#fdae6b", "#a1d99b",
          "#dadaeb", "#bd9e39", "#ad494a", "#a55194", "#5254a3", "#8ca252", "#b5cf6b", "#e7969c")


def action_colour(ident: int) -> str:
    """The colour of action ``ident`` in every figure."""
    fixed = _ACTION_COLOURS.get(ident)
    if fixed is not None:
        return fixed
    return _SPARE[ident % len(_SPARE)]


def action_colours(idents: range | list[int] | None = None) -> dict[int, str]:
    """``{id: colour}`` for ``idents`` (default: the 45 IDs of the five-primitive table)."""
    return {i: action_colour(i) for i in (idents if idents is not None else range(5 * CLASSES_PER_PRIMITIVE))}


#: How strongly action shading is drawn behind a curve (the curve stays readable on top).
ACTION_ALPHA = 0.28

MODE_COLOURS: dict[str, str] = {"mobility": "#4c72b0", "manipulation": "#dd8452"}
UNKNOWN_MODE = "#7f7f7f"

#: Course features (trackd.sim.course kinds) and the fixed parts of a course, with legend labels.
FEATURE_COLOURS: dict[str, str] = {
    "small": "#a6761d", "large": "#6b4513", "stair": "#b15928", "push": "#ff7f0e",
    "topple": "#d62728", "slip": "#17becf", "door": "#000000",
}
FEATURE_LABELS: dict[str, str] = {
    "small": "small obstacle", "large": "large obstacle", "stair": "stair", "push": "push (side force)",
    "topple": "topple", "slip": "slippery floor", "door": "door (wall)",
}

#: Events drawn as vertical lines: marks carry their label, the others their kind.
EVENT_COLOURS: dict[str, str] = {"mark": "#6a3d9a", "estop": "#e31a1c", "safe-stop": "#fb9a99",
                                 "fault": "#b10026", "override": "#fdbf6f"}

#: The robot's path and its heading (sim show, the run viewer).
PATH_COLOUR = "#1f77b4"
HEADING_COLOUR = "#2ca02c"
CURSOR_COLOUR = "#e31a1c"

#: Signals (the four observations, the robot's height and pitch): black on coloured shading.
SIGNAL_COLOUR = "#000000"
PITCH_COLOUR = "#6a3d9a"

#: Training curves: one colour per run (training), the role by the line style, so that a run's
#: train and validation curves read as one pair.
RUN_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
ROLE_STYLES: dict[str, str] = {"train": "-", "val": "--"}
BASELINE_COLOUR = "#7f7f7f"
BASELINE_STYLE = ":"


def run_colour(index: int) -> str:
    """The colour of the ``index``-th run (training, comparison) of a figure."""
    return RUN_COLOURS[index % len(RUN_COLOURS)]


def palette() -> dict[str, object]:
    """Everything above as one JSON-able dict (the run viewer draws with it)."""
    return {
        "actions": {str(k): v for k, v in action_colours().items()},
        "action_alpha": ACTION_ALPHA,
        "modes": dict(MODE_COLOURS),
        "features": dict(FEATURE_COLOURS),
        "feature_labels": dict(FEATURE_LABELS),
        "events": dict(EVENT_COLOURS),
        "path": PATH_COLOUR,
        "heading": HEADING_COLOUR,
        "cursor": CURSOR_COLOUR,
        "signal": SIGNAL_COLOUR,
    }
