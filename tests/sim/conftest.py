from __future__ import annotations

import pytest

from trackd.plugins import PluginHost
from trackd.testing import bare_host


@pytest.fixture(scope="session")
def sim_host() -> PluginHost:
    """Primitives, idle, the delivery mission and the expert: all a simulated run needs."""
    from trackd_plugins import delivery, expert

    host = bare_host()
    host.register(delivery, "delivery")
    host.register(expert, "expert")
    return host
