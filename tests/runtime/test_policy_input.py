"""What a policy's ``step`` receives in the daemon, as docs/plugins.md promises: float32, shape
(4,), finite, with a sonar that hears no echo reading as [sonar] max_cm."""

import math

import numpy as np
import pytest

from trackd.runtime.daemon import Daemon

from .fakes import make_config
from .test_daemon import run_daemon

pytestmark = pytest.mark.timeout(60)


async def test_step_gets_a_float32_vector_of_four_and_no_echo_is_max_cm(tmp_path, host, fake):
    fake.link.distance_cm = math.nan  # the HC-SR04 heard no echo, every time
    seen = []
    step = fake.policy.step
    fake.policy.step = lambda observation: (seen.append(observation.copy()), step(observation))[1]
    daemon = Daemon(make_config(tmp_path, sonar={"max_cm": 350.0}), host, install_signals=False)
    await run_daemon(daemon, lambda d: len(seen) > 3)
    for observation in seen:
        assert isinstance(observation, np.ndarray) and observation.dtype == np.float32 and observation.shape == (4,)
        assert np.isfinite(observation).all()
        assert observation[3] == 350.0
