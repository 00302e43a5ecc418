"""Correction runs: the operator takes over where a learned controller goes wrong, and only there."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

from trackd.config import load_config
from trackd.learn.dataset import build_windows, read_run
from trackd.model.actions import IDLE_ID
from trackd.model.records import SOURCE_TELEOP
from trackd.plugins import get_host
from trackd.sim.demonstrator import CorrectingTeleop
from trackd.sim.session import sim_config
from trackd_reproduction.courses import demo_course
from trackd_reproduction.record import record_corrections

FORWARD, ARC, BACK = 14, 11, 3
WINDOWS = {"mobility": 25, "manipulation": 55}


@dataclass
class ScriptedOperator:
    """Stands in for the demonstrator: holds whatever the test sets."""

    action: int = FORWARD

    def act(self, now: float) -> int:
        return self.action


def _rig(m: int = 3):
    operator = ScriptedOperator()
    controller = SimpleNamespace(mission=SimpleNamespace(mode="mobility"), last_tick=None)
    teleop = CorrectingTeleop(operator, controller, {"mobility": m, "manipulation": 5})
    return operator, controller, teleop


def _tick(controller, applied: int, proposed: int | None = None) -> None:
    controller.last_tick = SimpleNamespace(applied=applied, proposed=applied if proposed is None else proposed)


def test_no_takeover_while_the_policy_fills_its_window_or_agrees():
    operator, controller, teleop = _rig(m=3)
    operator.action = FORWARD
    assert teleop.poll(0.0) is None  # no tick yet
    for i in range(2):  # the policy idles m - 1 ticks while its window fills: not its choice
        _tick(controller, IDLE_ID)
        assert teleop.poll(0.1 * (i + 1)) is None
    for i in range(5):
        _tick(controller, FORWARD)
        assert teleop.poll(1.0 + 0.1 * i) is None
    assert teleop.takeovers == 0 and teleop.corrected_ticks == 0


def test_takes_over_at_the_first_disagreement_and_hands_back_after_agreement():
    operator, controller, teleop = _rig(m=1)
    _tick(controller, FORWARD)
    assert teleop.poll(0.0) is None
    operator.action = ARC  # the operator wants to steer; the policy drove on
    command = teleop.poll(0.1)
    assert command is not None and command.deadman and command.action == ARC
    assert teleop.takeovers == 1
    # The policy keeps proposing forward: the operator keeps the sticks.
    for i in range(5):
        _tick(controller, ARC, proposed=FORWARD)
        command = teleop.poll(0.2 + 0.1 * i)
        assert command is not None and command.action == ARC
    # Three ticks of the policy proposing what the operator holds: it hands back.
    results = []
    for i in range(3):
        _tick(controller, ARC, proposed=ARC)
        results.append(teleop.poll(1.0 + 0.1 * i))
    assert results[0] is not None and results[1] is not None and results[2] is None
    _tick(controller, ARC)
    assert teleop.poll(2.0) is None
    assert teleop.takeovers == 1
    assert teleop.corrected_ticks == 1 + 5 + 2


def test_manipulation_is_never_corrected_and_a_mode_switch_releases():
    operator, controller, teleop = _rig(m=1)
    _tick(controller, FORWARD)
    teleop.poll(0.0)
    operator.action = BACK
    assert teleop.poll(0.1) is not None  # engaged in mobility
    controller.mission.mode = "manipulation"
    for i in range(10):
        _tick(controller, IDLE_ID)
        assert teleop.poll(0.2 + 0.1 * i) is None
    controller.mission.mode = "mobility"
    _tick(controller, IDLE_ID)
    assert teleop.poll(2.0) is None  # a fresh mobility window: the policy gets its first choice first


def test_a_correction_run_labels_only_the_operators_ticks(tmp_path):
    host = get_host()
    # A controller that never moves (the idle policy): the operator must drive it all the way.
    config = sim_config(load_config("etc/trackd-sim-learned.toml", host), policy="idle")
    demo, teleop = record_corrections(demo_course("door", 7), 7, config, WINDOWS, tmp_path, host=host)
    assert demo.path.name == "corrections-s7.tdlog" and demo.path.exists()
    assert demo.result.success, demo.result.reason
    assert teleop.takeovers >= 2  # out of the first window, and again after the delivery
    run = read_run(demo.path)
    sources = {t.source for t in run.ticks}
    assert SOURCE_TELEOP in sources and sources - {SOURCE_TELEOP}
    assert sum(t.source == SOURCE_TELEOP for t in run.ticks) == teleop.corrected_ticks
    # Manipulation stayed the policy's; the operator's mobility ticks make windows.
    assert all(t.source != SOURCE_TELEOP for t in run.ticks if t.mode == "manipulation")
    windows = build_windows([run], mode="mobility", window=WINDOWS["mobility"], classes=host.primitives().num_classes)
    assert len(windows) == sum(1 for t in run.ticks if t.source == SOURCE_TELEOP and t.mode == "mobility") > 0

