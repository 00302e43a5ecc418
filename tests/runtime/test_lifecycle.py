"""One lifecycle per run, and a start-up that fails half-way undoes exactly what it did."""

import asyncio

import pytest

from trackd.errors import TrackdError
from trackd.runtime.daemon import Daemon, Lifecycle
from trackd.runtime.shutdown import Cleanups, StageRunner

from .fakes import make_config

pytestmark = pytest.mark.timeout(60)


async def test_the_lifecycle_goes_starting_running_stopping_stopped(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    seen = [daemon.state]
    task = asyncio.create_task(daemon.run())
    while not daemon.ready.is_set():
        await asyncio.sleep(0.02)
    seen.append(daemon.state)
    assert daemon.control.status()["ready"] is True
    daemon.request_stop("test")
    original = daemon._shutdown

    async def watched():
        shutting = asyncio.create_task(original())
        await asyncio.sleep(0)
        seen.append(daemon.state)
        await shutting

    daemon._shutdown = watched
    await asyncio.wait_for(task, 10)
    seen.append(daemon.state)
    assert seen == [Lifecycle.STARTING, Lifecycle.RUNNING, Lifecycle.STOPPING, Lifecycle.STOPPED]


async def test_a_failed_start_undoes_what_started_and_frees_the_lock(tmp_path, host, fake):
    # The control socket cannot be created (its directory is a file): start fails after the
    # link, sinks, worker and tasks have started.
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    config = make_config(tmp_path, control={"socket": str(blocker / "ctl.sock"), "group": ""})
    daemon = Daemon(config, host, install_signals=False)
    with pytest.raises((TrackdError, OSError)):
        await daemon.run()
    assert daemon.state is Lifecycle.STOPPED
    assert fake.link.closed and not daemon.lock.held
    assert daemon.tasks.names() == []
    # nothing is left holding the runtime dir: the next daemon starts
    again = Daemon(make_config(tmp_path), host, install_signals=False)
    task = asyncio.create_task(again.run())
    while not again.ready.is_set():
        await asyncio.sleep(0.02)
    again.request_stop("test")
    await asyncio.wait_for(task, 10)


async def test_cleanups_run_last_first_and_a_failing_step_does_not_stop_the_rest():
    done = []
    cleanups = Cleanups()
    cleanups.push("first", lambda: done.append("first"), stage=False)

    async def broken():
        raise RuntimeError("disk gone")

    cleanups.push("second", broken)
    cleanups.push("third", lambda: done.append("third"))
    stages = []
    await cleanups.unwind(StageRunner(stages, 1.0))
    assert done == ["third", "first"]
    assert [(s.name, s.ok) for s in stages] == [("third", True), ("second", False)]
    assert "disk gone" in stages[1].detail and len(cleanups) == 0
