import asyncio
import inspect

import pytest

from trackd.plugins import PluginHost

from .fakes import FakePlugin


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """Run ``async def`` tests on a fresh event loop (no pytest-asyncio needed)."""
    if inspect.iscoroutinefunction(pyfuncitem.obj):
        names = pyfuncitem._fixtureinfo.argnames
        asyncio.run(pyfuncitem.obj(**{name: pyfuncitem.funcargs[name] for name in names}))
        return True
    return None


@pytest.fixture
def fake():
    return FakePlugin()


@pytest.fixture
def host(fake):
    host = PluginHost()
    host.register(fake, "fake-test")
    return host
