import pytest

from trackd.plugins import PluginHost

from .fakes import FakePlugin


@pytest.fixture
def fake():
    return FakePlugin()


@pytest.fixture
def host(fake):
    host = PluginHost()
    host.register(fake, "fake-test")
    return host
