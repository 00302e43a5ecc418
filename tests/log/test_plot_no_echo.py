"""`log plot` draws a sonar read with no echo where `log view` and the policy have it: at the
sonar filter's far limit ([sonar] max_cm), never at 0 cm where it would read as an obstacle."""

import math

import pytest

from trackd.model.records import SonarSample, Tick

matplotlib = pytest.importorskip("matplotlib")


def run_with_lost_echoes(far_cm: float):
    records = []
    for i in range(20):
        heard = i % 4 != 0
        records.append(SonarSample(i * 0.05, i * 50, 120.0 if heard else math.nan))
        if i % 2 == 0:
            records.append(Tick(i * 0.05, i // 2, "mobility", [0.0, 0.0, 0.0, 120.0 if heard else far_cm], [0.0] * 4,
                                4, 4, "policy", 0.0, []))
    return records


def no_echo_marks(fig):
    return [line for ax in fig.axes for line in ax.get_lines() if line.get_label().startswith("no echo")]


@pytest.mark.parametrize("header,far", [({}, 400.0), ({"config": {"sonar": {"max_cm": 250.0}}}, 250.0)])
def test_no_echo_is_drawn_at_the_far_limit_the_ticks_hold(header, far):
    matplotlib.use("Agg")
    from trackd.log.plot import draw_records

    records = run_with_lost_echoes(far)
    fig, drawn = draw_records(header, records, title="echoes")
    marks = no_echo_marks(fig)
    assert drawn["no_echo"] == 5 and len(marks) == 1
    assert list(marks[0].get_ydata()) == [far] * 5
    # The tick's distance for the same lost echo (what `log view` draws) is that same value.
    assert {r.obs[3] for r in records if isinstance(r, Tick)} == {120.0, far}


def test_a_hostile_max_cm_in_the_header_falls_back_to_400():
    from trackd.log.plot import no_echo_cm

    for bad in ("far", -1, math.inf, True, None, [400]):
        assert no_echo_cm({"config": {"sonar": {"max_cm": bad}}}) == 400.0
    assert no_echo_cm({"config": "not a table"}) == 400.0
