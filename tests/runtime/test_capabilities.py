"""What plugins offer each other and the runtime, by type: ``context.provide(Kind, obj)`` and
``context.capability(Kind)``. The runtime knows one kind, :class:`CourseOutcome`: ``trackd run
--demo`` (``stop_when_done``) stops once the offered course has an outcome, and a run with none
on offer (a real robot) goes on."""

import asyncio

import pytest

from trackd.config import Config
from trackd.interfaces import CourseOutcome, Link, MissionController, PluginContext
from trackd.model.actions import PrimitiveTable
from trackd.runtime.daemon import Daemon

from .fakes import FakeLink, make_config

pytestmark = pytest.mark.timeout(60)


class Course:
    def __init__(self) -> None:
        self.outcome: str | None = None


def context() -> PluginContext:
    return PluginContext(Config(), PrimitiveTable.default())


def test_a_capability_is_what_was_offered_under_its_class_and_none_before():
    ctx = context()
    assert ctx.capability(CourseOutcome) is None
    first, second = Course(), Course()
    ctx.provide(CourseOutcome, first)
    assert ctx.capability(CourseOutcome) is first
    ctx.provide(CourseOutcome, second)  # a later offer of the same kind replaces it
    assert ctx.capability(CourseOutcome) is second


def test_an_offer_that_is_not_what_it_claims_is_refused_in_one_line():
    ctx = context()
    with pytest.raises(TypeError, match=r"^provide\(\): a object is not a CourseOutcome$"):
        ctx.provide(CourseOutcome, object())
    with pytest.raises(TypeError, match="keyed by a class"):
        ctx.provide("course", Course())  # type: ignore[arg-type]
    assert ctx.capability(CourseOutcome) is None


def test_a_protocol_that_cannot_be_checked_at_run_time_is_taken_as_offered():
    ctx = context()
    mission = object()
    ctx.provide(MissionController, mission)  # not runtime-checkable: the offerer answers for it
    assert ctx.capability(MissionController) is mission


def test_the_link_contract_knows_no_course():
    # A real robot's link has nothing to say about a course: the link needs no ended() or outcome.
    assert not hasattr(Link, "ended")
    assert isinstance(FakeLink(), Link)


def course_host(course: Course | None):
    """The fake link, with the course offered by its transport's factory (None: no offer)."""
    from trackd import hookimpl
    from trackd.plugins import PluginHost

    from .fakes import ForwardPolicy

    link = FakeLink()

    class Plugin:
        @hookimpl
        def trackd_register_transports(self, register):
            def make(options, ctx):
                if course is not None:
                    ctx.provide(CourseOutcome, course)
                return link

            register("fake", make, description="test link on a course")

        @hookimpl
        def trackd_register_policies(self, register):
            register("forward", lambda options, ctx: ForwardPolicy(), description="test policy")

    host = PluginHost()
    host.register(Plugin(), "course-test")
    return host


async def test_a_demo_run_stops_once_the_offered_course_has_an_outcome(tmp_path):
    course = Course()
    daemon = Daemon(make_config(tmp_path), course_host(course), stop_when_done=True, duration_s=30,
                    install_signals=False)
    task = asyncio.create_task(daemon.run())
    await asyncio.wait_for(daemon.ready.wait(), 10)
    assert not task.done()
    course.outcome = "delivered"
    result = await asyncio.wait_for(task, 10)
    assert result.reason == "course ended: delivered"
    assert result.outcome == "delivered"


async def test_a_run_that_is_not_a_demo_goes_on_and_reports_the_outcome_at_its_end(tmp_path):
    course = Course()
    course.outcome = "toppled"
    daemon = Daemon(make_config(tmp_path), course_host(course), duration_s=0.5, install_signals=False)
    result = await asyncio.wait_for(daemon.run(), 10)
    assert result.reason == "duration 0.5 s reached"
    assert result.outcome == "toppled"


async def test_a_demo_run_with_no_course_on_offer_goes_on_until_its_duration(tmp_path):
    daemon = Daemon(make_config(tmp_path), course_host(None), stop_when_done=True, duration_s=0.5,
                    install_signals=False)
    result = await asyncio.wait_for(daemon.run(), 10)
    assert result.reason == "duration 0.5 s reached"
    assert result.outcome is None


def test_a_teleop_source_finds_the_mission_controller_the_run_drives_by():
    from trackd import hookimpl
    from trackd.testing import run_on_course

    seen = []

    class Watcher:
        async def run(self) -> None:
            await asyncio.Event().wait()

        def poll(self, now):
            return None

    class Plugin:
        @hookimpl
        def trackd_register_teleops(self, register):
            def make(options, ctx):
                seen.append(ctx.capability(MissionController))
                return Watcher()

            register("watcher", make)

    run = run_on_course([Plugin()], {"teleop": {"source": "watcher"}}, seconds=0.5)
    (mission,) = seen
    assert mission is not None and mission.mode == "mobility"
    assert run.result.ticks > 0
