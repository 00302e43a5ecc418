import pytest

from trackd.errors import InputError, UnknownNameError
from trackd.model.actions import (
    DEFAULT_PRIMITIVES,
    IDLE,
    IDLE_ID,
    PAPER_ACTION_IDS,
    Action,
    ArmPrimitive,
    PrimitiveTable,
    action_id,
    mix,
)

# The paper's Table "Definition of The Used Actions": ID -> (arm, steering, movement).
PAPER_TABLE = {
    1: ("middle", -1, 0),
    3: ("middle", 0, -1),
    4: ("middle", 0, 0),
    5: ("middle", 0, 1),
    7: ("middle", 1, 0),
    13: ("back", 0, 0),
    14: ("back", 0, 1),
    22: ("recover-left", 0, 0),
    31: ("recover-right", 0, 0),
    40: ("deliver", 0, 0),
}


@pytest.mark.parametrize("ident", sorted(PAPER_TABLE))
def test_every_row_of_the_paper_table(ident):
    table = PrimitiveTable.default()
    arm_name, steer, move = PAPER_TABLE[ident]
    arm = table.index(arm_name)
    assert action_id(arm, steer, move) == ident
    assert table.decode(ident) == Action(arm, steer, move)


def test_paper_ids_constant_matches_the_table():
    assert PAPER_ACTION_IDS == tuple(sorted(PAPER_TABLE))


# Eq. 2 for all nine (u_m, u_s) pairs, written out rather than recomputed.
MIXING = {
    (1, 0): (1, 1),
    (-1, 0): (-1, -1),
    (0, 0): (0, 0),
    (0, -1): (-1, 1),  # turn left in place
    (0, 1): (1, -1),
    (1, -1): (0, 1),  # forward + left: the left track stops
    (1, 1): (1, 0),
    (-1, -1): (-1, 0),
    (-1, 1): (0, -1),
}


@pytest.mark.parametrize(("move", "steer"), sorted(MIXING))
def test_motor_mixing_all_nine_pairs(move, steer):
    assert mix(move, steer) == MIXING[(move, steer)]
    assert Action(0, steer, move).motors() == MIXING[(move, steer)]


def test_idle_is_id_4_and_round_trips():
    assert IDLE_ID == 4
    assert Action.from_id(4) == IDLE and IDLE.is_idle
    assert not Action.from_id(5).is_idle


def test_every_id_round_trips_through_decode():
    table = PrimitiveTable.default()
    assert table.num_classes == 45
    for ident in range(table.num_classes):
        assert table.decode(ident).id == ident


def test_ids_outside_the_table_are_refused():
    table = PrimitiveTable.default()
    with pytest.raises(ValueError, match="outside 0..44"):
        table.decode(45)
    with pytest.raises(ValueError):
        table.decode(-1)


@pytest.mark.parametrize("bad", [2, -2, 0.5])
def test_channel_values_outside_minus_one_to_one_are_refused(bad):
    with pytest.raises(ValueError):
        mix(bad, 0)
    with pytest.raises(ValueError):
        action_id(0, bad, 0)


def test_adding_a_primitive_grows_the_class_count_by_nine():
    table = PrimitiveTable.default()
    wave = ArmPrimitive("wave", (90, 90, 90, 90, 90, 10), 0.5, 1.5)
    assert table.add(wave) == 5
    assert table.num_classes == 54
    assert table.describe(action_id(5, 0, 0)) == "49:wave/none/stop"


def test_duplicate_primitive_names_are_refused():
    table = PrimitiveTable.default()
    with pytest.raises(InputError, match="registered twice"):
        table.add(DEFAULT_PRIMITIVES[1])


def test_unknown_primitive_name_lists_known_ones():
    with pytest.raises(UnknownNameError, match="known: back, deliver, middle"):
        PrimitiveTable.default().index("juggle")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(joints=(90,) * 5), "6 joint targets"),
        (dict(joints=(90,) * 5 + (200,)), "0..180"),
        (dict(moving_time_s=2.0, duration_s=1.0), "moving_time_s <= duration_s"),
        (dict(name="no spaces"), "letters, digits"),
    ],
)
def test_malformed_primitives_are_refused(kwargs, match):
    base = dict(name="p", joints=(90,) * 6, moving_time_s=1.0, duration_s=1.0)
    with pytest.raises(InputError, match=match):
        ArmPrimitive(**{**base, **kwargs})


def test_paper_durations():
    by_name = {p.name: p for p in DEFAULT_PRIMITIVES}
    assert by_name["back"].duration_s == 1.0
    assert by_name["middle"].duration_s == 1.0
    assert by_name["recover-left"].duration_s == by_name["recover-right"].duration_s == 2.0
    assert by_name["deliver"].duration_s == 5.0
