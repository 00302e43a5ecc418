"""The numpy sliding-window runtime gives the logits of a plain torch LSTM over each full window."""

import numpy as np
import pytest
import torch

from tests.learn.conftest import observations, tiny_net
from trackd.inference.sliding import SlidingWindowLSTM, window_logits


def reference_logits(net, obs: np.ndarray, window: int) -> np.ndarray:
    """Straightforward reference: nn.LSTM from a zero state over every full window, float64."""
    windows = np.stack([obs[t - window + 1 : t + 1] for t in range(window - 1, len(obs))])
    ref = net.double().eval()
    with torch.no_grad():
        out = ref(torch.as_tensor(windows, dtype=torch.float64)).numpy()
    net.float()
    return out


@pytest.mark.parametrize("window,layers", [(1, 2), (5, 2), (12, 2), (7, 1), (6, 3)])
def test_every_tick_matches_full_window_recompute(window, layers):
    net = tiny_net(window=window, layers=layers)
    obs = observations(40)
    runner = SlidingWindowLSTM(net.to_weights(), window)
    got = [runner.push(o) for o in obs]
    assert all(g is None for g in got[: window - 1])
    ours = np.stack(got[window - 1 :])
    ref = reference_logits(net, obs, window)
    np.testing.assert_allclose(ours, ref, atol=1e-5, rtol=0)
    # and the argmax — the action — is the same wherever the reference is not a near tie
    top2 = np.sort(ref, axis=1)[:, -2:]
    clear = (top2[:, 1] - top2[:, 0]) > 1e-4
    assert np.array_equal(ours.argmax(1)[clear], ref.argmax(1)[clear])


def test_float64_runtime_is_tighter():
    net = tiny_net(window=9)
    obs = observations(30)
    runner = SlidingWindowLSTM(net.to_weights(), 9, dtype=np.float64)
    ours = np.stack([runner.push(o) for o in obs][8:])
    np.testing.assert_allclose(ours, reference_logits(net, obs, 9), atol=1e-9, rtol=0)


def test_reset_starts_afresh_with_no_output_until_window_full():
    net = tiny_net(window=5)
    obs = observations(20)
    runner = SlidingWindowLSTM(net.to_weights(), 5)
    for o in obs[:8]:
        runner.push(o)
    runner.reset()
    got = [runner.push(o) for o in obs[8:]]
    assert all(g is None for g in got[:4])
    np.testing.assert_allclose(np.stack(got[4:]), reference_logits(net, obs[8:], 5), atol=1e-5, rtol=0)


def test_no_echo_reads_as_far_limit_in_both_runtimes():
    net = tiny_net(window=4)
    obs = observations(10)
    obs[3, 3] = np.nan
    obs[6, 0] = np.inf
    runner = SlidingWindowLSTM(net.to_weights(), 4)
    ours = np.stack([runner.push(o) for o in obs][3:])
    assert np.all(np.isfinite(ours))
    np.testing.assert_allclose(ours, reference_logits(net, obs, 4), atol=1e-5, rtol=0)


def test_numpy_full_window_reference_agrees():
    net = tiny_net(window=6)
    obs = observations(15)
    windows = np.stack([obs[t - 5 : t + 1] for t in range(5, 15)])
    np.testing.assert_allclose(window_logits(net.to_weights(), windows), reference_logits(net, obs, 6), atol=1e-9)


def test_wrong_observation_width_is_refused():
    runner = SlidingWindowLSTM(tiny_net().to_weights(), 5)
    with pytest.raises(ValueError, match="3 features"):
        runner.push(np.zeros(3))


def test_act_alone_catches_up_on_the_deferred_advance():
    net = tiny_net(window=6)
    obs = observations(25)
    pushed, acted = SlidingWindowLSTM(net.to_weights(), 6), SlidingWindowLSTM(net.to_weights(), 6)
    a = [pushed.push(o) for o in obs][5:]
    b = [acted.act(o) for o in obs][5:]
    assert acted.pending and not pushed.pending
    np.testing.assert_array_equal(np.stack(a), np.stack(b))
