import math

import numpy as np
import pytest

from trackd.core.filters import ButterworthLowPass, SonarFilter, YawUnwrapper, wrap_deg
from trackd.core.observation import ObservationBuilder
from trackd.errors import InputError
from trackd.model.records import ImuSample, SonarSample


def test_wrap_deg_folds_into_half_open_range():
    assert wrap_deg(190.0) == pytest.approx(-170.0)
    assert wrap_deg(-190.0) == pytest.approx(170.0)
    assert wrap_deg(180.0) == pytest.approx(-180.0)
    assert wrap_deg(0.0) == 0.0


def test_unwrapper_keeps_yaw_continuous_across_180():
    unwrap = YawUnwrapper()
    out = [unwrap(y) for y in (170.0, 179.0, -179.0, -170.0, 179.0)]
    assert out == pytest.approx([170.0, 179.0, 181.0, 190.0, 179.0])


def test_lowpass_rejects_cutoff_at_or_above_nyquist():
    with pytest.raises(InputError, match="half the sampling rate"):
        ButterworthLowPass(15.0, 30.0)
    with pytest.raises(InputError):
        ButterworthLowPass(0.0, 30.0)


def test_lowpass_passes_dc_without_startup_transient():
    lp = ButterworthLowPass(3.0, 30.0, order=1, channels=3)
    for _ in range(5):
        y = lp([10.0, -5.0, 2.0])
    assert y == pytest.approx([10.0, -5.0, 2.0])


def test_lowpass_step_response_and_attenuation():
    rate, cutoff = 30.0, 3.0
    lp = ButterworthLowPass(cutoff, rate, order=1, channels=1)
    lp([0.0])
    step = [float(lp([1.0])[0]) for _ in range(30)]
    assert 0.2 < step[0] < 0.6  # moves at once, but not all the way
    assert all(b >= a for a, b in zip(step, step[1:]))
    assert step[-1] == pytest.approx(1.0, abs=1e-3)
    # A 12 Hz tone (above the 5 Hz the 10 Hz tick can represent) comes out attenuated.
    lp = ButterworthLowPass(cutoff, rate, order=2, channels=1)
    t = np.arange(300) / rate
    out = np.array([lp([math.sin(2 * math.pi * 12.0 * ti)])[0] for ti in t])
    assert np.abs(out[60:]).max() < 0.15


@pytest.mark.parametrize("order", [1, 2, 3, 4])
@pytest.mark.parametrize("cutoff", [0.5, 3.0, 8.0, 14.0])
def test_lowpass_is_the_butterworth_design_of_scipy(order, cutoff):
    from scipy import signal

    rng = np.random.default_rng(order)
    x = rng.normal(size=200)
    lp = ButterworthLowPass(cutoff, 30.0, order=order, channels=1)
    streamed = np.array([lp([v])[0] for v in x])
    sos = signal.butter(order, cutoff, fs=30.0, output="sos")
    batch, _ = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])
    assert streamed == pytest.approx(batch, abs=1e-9)


def test_lowpass_filters_channels_independently():
    lp = ButterworthLowPass(3.0, 30.0, order=2, channels=2)
    lp([0.0, 5.0])
    out = lp([1.0, 5.0])
    assert out[1] == pytest.approx(5.0) and 0 < out[0] < 1
    with pytest.raises(ValueError):
        lp([1.0])


def test_sonar_filter_drops_a_single_spike_but_follows_a_real_change():
    f = SonarFilter(min_cm=2.0, max_cm=400.0, outlier_cm=40.0, confirm=3)
    assert [f(d) for d in (100.0, 101.0, 99.0)] == [100.0, 101.0, 99.0]
    assert f(300.0) is None  # a stray echo
    assert f(100.0) == 100.0
    # An obstacle comes into view: three agreeing readings make it real.
    assert f(30.0) is None
    assert f(31.0) is None
    assert f(30.0) == 30.0
    assert f(29.0) == 29.0
    assert f.rejected == 3


def test_sonar_no_echo_reads_as_max_range_and_too_close_is_dropped():
    f = SonarFilter(min_cm=2.0, max_cm=400.0, outlier_cm=40.0)
    assert f(float("nan")) == 400.0
    assert f(500.0) == 400.0
    assert f(1.0) is None
    # One lost echo near the wall is an outlier, not "nothing in range".
    g = SonarFilter()
    for _ in range(3):
        g(12.0)
    assert g(float("nan")) is None
    assert g(12.0) == 12.0


def test_observation_is_yaw_relative_to_first_heading_and_wraps():
    b = ObservationBuilder(30.0, 3.0)
    obs = b.observe(0.0)
    assert not obs.complete and obs.ages_s[0] == math.inf
    for i in range(60):  # the heading sweeps across ±180
        b.on_imu(ImuSample(i / 30.0, i * 33, 170.0 + i if 170 + i <= 180 else 170.0 + i - 360.0, 1.0, -2.0))
    b.on_sonar(SonarSample(2.0, 2000, 80.0))
    obs = b.observe(2.05)
    assert obs.complete
    yaw_rel, pitch, roll, dist = obs.values
    assert 50.0 < yaw_rel < 60.0  # ~59° turned, a little filter lag
    assert (pitch, roll, dist) == pytest.approx((1.0, -2.0, 80.0))
    assert obs.ages_s[0] == pytest.approx(2.05 - 59 / 30.0)
    assert obs.ages_s[3] == pytest.approx(0.05)
    b.rebase()
    assert b.observe(2.1).values[0] == pytest.approx(0.0)


def test_observation_pinned_reference_and_corrupt_samples():
    b = ObservationBuilder(30.0, 3.0, yaw_ref_deg=-170.0)
    b.on_imu(ImuSample(0.0, 0, 170.0, 0.0, 0.0))
    b.on_imu(ImuSample(0.1, 0, float("nan"), 0.0, 0.0))  # ignored, does not poison the state
    b.rebase()  # pinned: a resume keeps it
    assert b.observe(0.1).values[0] == pytest.approx(-20.0)
    assert b.imu_t == 0.0
