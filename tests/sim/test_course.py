"""Courses: the shipped TOML files, the generator, and clear errors for bad course files."""

from __future__ import annotations

import pytest

from trackd.errors import InputError
from trackd.sim.course_files import course_names, load_course
from trackd.sim.generator import random_course, teach_course


def test_paper_demo_is_the_papers_combined_demo_in_order():
    course = load_course("paper-demo")
    kinds = [(f.kind, f.side if f.kind == "topple" else "") for f in course.features]
    assert kinds == [
        ("small", ""), ("small", ""), ("small", ""),  # (1) three small obstacles
        ("topple", "left"),  # (2) pushed over to the left, steer right after
        ("topple", "right"),  # (3) toppled to the right, steer left after
        ("push", ""),  # (4) heading perturbed
        ("large", ""), ("small", ""),  # (5) a large obstacle and a small one
        ("topple", "left"),  # (6)
        ("stair", ""),  # (7) a three-step stair
    ]
    topples = [f for f in course.features if f.kind == "topple"]
    assert topples[0].turn_deg > 0 and topples[1].turn_deg < 0  # recover, then steer right / left
    assert [f for f in course.features if f.kind == "stair"][0].steps == 3
    assert course.wall_x == course.length_m  # (8), (9): the door at the end


def test_test_course_differs_in_size_position_and_yaw():
    demo, test = load_course("paper-demo"), load_course("test-variants")
    def obstacles(c):
        return {(f.x_m, f.height_cm, f.length_cm, f.yaw_deg, f.side) for f in c.features if f.kind in ("small", "large")}
    assert not obstacles(demo) & obstacles(test)
    assert any(f.yaw_deg for f in test.features) and any(f.side != "both" for f in test.features)
    assert set(course_names()) >= {"paper-demo", "test-variants"}


def test_generator_is_repeatable_and_scales_with_difficulty():
    assert random_course(3) == random_course(3)
    assert random_course(3) != random_course(4)
    easy = [len(random_course(s, 0.0).features) for s in range(30)]
    hard = [len(random_course(s, 1.0).features) for s in range(30)]
    assert sum(hard) > sum(easy)
    assert load_course("random:3") == random_course(3)
    assert load_course("random:3:0.8") == random_course(3, 0.8)


@pytest.mark.parametrize("spec", ["random:", "random:x", "random:1:2:3", "random:1:hard"])
def test_bad_random_spec_says_the_form(spec):
    with pytest.raises(InputError, match="random:SEED"):
        load_course(spec)


def test_difficulty_out_of_range():
    with pytest.raises(InputError, match="0..1"):
        random_course(1, 1.5)


def test_unknown_course_lists_the_shipped_ones():
    with pytest.raises(InputError, match="paper-demo"):
        load_course("no-such-course")


@pytest.mark.parametrize(("text", "message"), [
    ("name = 'x'\n", "length_m is required"),
    ("length_m = 5\ncolour = 1\n", "unknown key 'colour'"),
    ("length_m = 'far'\n", "length_m must be a number"),
    ("length_m = 0.2\n", "length_m must lie in"),
    ("length_m = 5\n[[feature]]\nkind = 'lava'\nx_m = 1\n", r"feature\[0\].kind: expected one of"),
    ("length_m = 5\n[[feature]]\nkind = 'small'\n", r"feature\[0\]: x_m is required"),
    ("length_m = 5\n[[feature]]\nkind = 'small'\nx_m = 4.9\nheight_cm = 2\n", r"feature\[0\].x_m: must lie in"),
    ("length_m = 5\n[[feature]]\nkind = 'small'\nx_m = 1\nheight_cm = 40\n", "height_cm"),
    ("length_m = 5\n[[feature]]\nkind = 'topple'\nx_m = 1\n", "left or the right"),
    ("length_m = 5\n[[feature]]\nkind = 'stair'\nx_m = 1\nsteps = 2.5\n", "steps: expected an integer"),
    ("length_m = 5\n[[feature]]\nkind = 'small'\nx_m = 1\nside = 'up'\n", "side: expected one of"),
    ("length_m = 5\n[[feature]]\nkind = 'slip'\nx_m = 1\nslip = 2\n", "slip: must lie in"),
    ("length_m = 5\nfeature = 3\n", "array of tables"),
    ("length_m = [\n", "invalid TOML"),
])
def test_bad_course_file_names_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        load_course(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_course_file_not_utf8(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b"length_m = 5\nname = '\xff'\n")
    with pytest.raises(InputError, match="not UTF-8 at byte 21"):
        load_course(path)


def test_course_round_trips_through_the_dict_a_log_header_stores():
    from trackd.sim.course import parse_course

    course = load_course("test-variants")
    again = parse_course(course.to_dict())
    assert again.features == course.features and again.length_m == course.length_m


SMALL_COURSE = "name = 'mine'\nlength_m = 5\n"


def test_a_shipped_name_is_the_shipped_course_even_beside_a_file_of_that_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper-demo").write_text(SMALL_COURSE)
    assert load_course("paper-demo").name == "paper-demo"
    assert load_course("./paper-demo").name == "mine"  # given as a path, it is the file


def test_a_name_with_a_slash_or_ending_in_toml_is_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper-demo.toml").write_text(SMALL_COURSE)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "c").write_text(SMALL_COURSE)
    assert load_course("paper-demo.toml").name == "mine"
    assert load_course("sub/c").name == "mine"
    with pytest.raises(InputError, match="missing.toml: cannot read course"):
        load_course("missing.toml")


def test_a_bare_name_that_is_only_a_local_file_says_how_to_name_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").write_text(SMALL_COURSE)
    with pytest.raises(InputError, match=r"unknown course 'mine'.*the file here is \./mine") as info:
        load_course("mine")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("difficulty", [0.0, 0.5, 1.0])
def test_a_teaching_course_holds_every_skill_to_both_sides_whatever_its_seed(difficulty):
    """Five random courses can hold no topple to one side, and a controller never shown one
    cannot learn it: a teaching course holds each skill, a topple and a push to each side."""
    for seed in range(40):
        course = load_course(f"teach:{seed}:{difficulty:g}")
        kinds = [f.kind for f in course.features]
        assert {"stair", "large", "slip"} <= set(kinds) and kinds.count("stair") == 1
        assert {f.side for f in course.features if f.kind == "topple"} == {"left", "right"}
        pushes = [f.turn_deg for f in course.features if f.kind == "push"]
        assert min(pushes) < 0 < max(pushes)
        assert len(course.features) >= max(7, 3 + round(7 * difficulty))  # a random course's count, or more
        assert course.name == f"teach-{seed}-d{difficulty:g}" and course == teach_course(seed, difficulty)


def test_teaching_courses_differ_by_seed_and_random_ones_are_as_they_were():
    assert teach_course(1) != teach_course(2)
    assert [f.kind for f in teach_course(1).features] != [f.kind for f in teach_course(2).features]
    # random:SEED is every figure's course: the generator's new kind must not move one of them.
    assert [(f.kind, f.x_m) for f in random_course(3).features] == [
        ("large", 0.8), ("small", 1.974), ("topple", 3.277), ("small", 4.53), ("small", 5.446),
        ("topple", 6.726), ("push", 7.875), ("small", 9.076)]


@pytest.mark.parametrize("spec", ["teach:", "teach:x", "teach:1:hard"])
def test_bad_teach_spec_says_the_form(spec):
    with pytest.raises(InputError, match="teach:SEED"):
        load_course(spec)
