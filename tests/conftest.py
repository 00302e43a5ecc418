import os

import pytest


@pytest.fixture(autouse=True)
def _no_plugin_filters_from_the_environment(monkeypatch):
    # A developer's shell may set these; tests decide for themselves.
    monkeypatch.delenv("TRACKD_PLUGINS", raising=False)
    monkeypatch.delenv("TRACKD_PLUGINS_DENY", raising=False)
    os.environ.setdefault("PYTHONHASHSEED", "0")
