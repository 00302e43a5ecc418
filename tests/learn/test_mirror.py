"""Mirror augmentation (``learn train --mirror``): every window is also trained on mirrored left
for right, so a policy taught turns to one side answers the same situation on the other side."""

import numpy as np
import pytest
import torch

from trackd.errors import InputError
from trackd.learn.dataset import WindowSet, mirror_arms, mirrored
from trackd.learn.train import TrainSettings, train
from trackd.model.actions import Action, PrimitiveTable, action_id

NAMES = PrimitiveTable.default().names  # middle, back, recover-left, recover-right, deliver
LEFT, RIGHT = NAMES.index("recover-left"), NAMES.index("recover-right")


def test_recoveries_swap_sides_and_the_rest_are_their_own_mirror():
    arms = mirror_arms(NAMES)
    assert arms[LEFT] == RIGHT and arms[RIGHT] == LEFT
    assert [arms[i] for i, n in enumerate(NAMES) if "left" not in n and "right" not in n] == \
        [i for i, n in enumerate(NAMES) if "left" not in n and "right" not in n]
    assert mirror_arms(["middle", "wave-left"]) == (0, 1)  # a side with no twin stays itself


def _windows(x: np.ndarray, y: list[int]) -> WindowSet:
    return WindowSet(x.astype(np.float32), np.asarray(y, dtype=np.int64), np.zeros(len(y), dtype=np.int64), ["r0"],
                     "mobility", x.shape[1], 45)


def test_a_mirrored_window_turns_the_other_way_with_the_twin_primitive():
    x = np.array([[[5.0, 2.0, -30.0, 120.0]] * 3, [[-1.0, 0.0, 4.0, float("nan")]] * 3])
    y = [action_id(LEFT, -1, 1), action_id(1, 1, 0)]  # recover-left steering left forward; back turning right
    both = mirrored(_windows(x, y), mirror_arms(NAMES))
    assert len(both) == 4 and list(both.run) == [0, 0, 0, 0]
    np.testing.assert_array_equal(both.x[:2], x.astype(np.float32))
    np.testing.assert_array_equal(both.x[2, 0], np.float32([-5.0, 2.0, 30.0, 120.0]))  # yaw, roll negated
    assert np.isnan(both.x[3, 0, 3]) and both.x[3, 0, 0] == 1.0
    assert [Action.from_id(int(i)) for i in both.y[2:]] == [Action(RIGHT, 1, 1), Action(1, -1, 0)]


def test_mirroring_refuses_what_it_cannot_mirror():
    ws = _windows(np.zeros((1, 2, 4)), [0])
    odd = WindowSet(ws.x, ws.y, ws.run, ws.runs, ws.mode, ws.window, ws.classes,
                    ("yaw_rel_deg", "pitch_deg", "roll_deg", "wheel_speed"))
    with pytest.raises(InputError, match="feature 'wheel_speed' has no known mirror image"):
        mirrored(odd, mirror_arms(NAMES))
    with pytest.raises(InputError, match="4 arm primitives give 36 actions, the runs have 45"):
        mirrored(ws, mirror_arms(NAMES[:4]))


def test_a_policy_taught_one_side_with_mirroring_answers_the_other():
    rng = np.random.default_rng(0)
    n, window = 400, 4
    yaw = rng.uniform(1.0, 10.0, n)  # every demo turned off to the left: the operator steered right
    x = np.zeros((n, window, 4))
    x[:, :, 0] = yaw[:, None]
    x[:, :, 3] = 150.0
    steer_right = action_id(1, 1, 1)
    half = n // 2
    x[half:, :, 0] = 0.0  # and on the heading: straight on
    y = [steer_right] * half + [action_id(1, 0, 1)] * (n - half)
    data = _windows(x, y)
    small = dict(hidden=16, batch=64, val_every=50, patience=100, lr=1e-2, threads=1, steps=150)
    probe = torch.from_numpy(np.full((1, window, 4), [-6.0, 0.0, 0.0, 150.0], dtype=np.float32))

    def answer(settings: TrainSettings) -> Action:
        net = train(data, None, settings).net.eval()
        with torch.no_grad():
            return Action.from_id(int(net(probe).argmax(1)))

    assert answer(TrainSettings(**small)).steer != -1  # never shown a turn off to the right
    assert answer(TrainSettings(mirror=mirror_arms(NAMES), **small)) == Action(1, -1, 1)  # steers left
