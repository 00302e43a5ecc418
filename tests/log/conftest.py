import sys

import pytest


@pytest.fixture(autouse=True)
def _logging_to_the_real_stderr():
    # The CLI configures structlog with the stream of the moment, which capsys closes afterwards.
    yield
    from trackd.logsetup import configure_logging

    configure_logging("warning", sys.__stderr__)
