"""The hard-course table: the shipped controllers, their teacher and the expert on the same courses, the same
numbers for any number of workers, and its block of the results page kept by make reproduce."""

from __future__ import annotations

import json

import pytest

from trackd.errors import InputError
from trackd_reproduction.hard_courses import BEGIN, END, hard_block, load_hard, run_hard_courses, write_hard
from trackd_reproduction.stages import DEFAULT_CONFIG

SMALL = {"courses": 1, "seed_sets": (401_000, 502_000), "difficulties": (1.0,)}


@pytest.fixture(scope="module")
def table():
    return run_hard_courses(DEFAULT_CONFIG, workers=1, say=lambda line: None, **SMALL)


def test_every_driver_drives_every_course_of_every_set(table):
    assert set(table["rows"]) == {"learned", "demonstrator", "expert"}
    for driver in ("learned", "demonstrator", "expert"):
        row = table["rows"][driver]["1"]
        assert row["courses"] == 2 and len(row["per_set"]) == 2
        assert row["delivered"] + sum(row["failures"].values()) == row["courses"]
    from trackd.sim.evaluate import evaluate
    from trackd_reproduction.hard_courses import _driver_config

    # The same course and seed as `trackd sim eval --seed 401000 -n 1 --difficulty 1` with the config.
    report = evaluate(_driver_config(str(DEFAULT_CONFIG), "learned"), 1, 401_000, 1.0)
    assert table["rows"]["learned"]["1"]["per_set"][0] == sum(r.success for r in report.runs)


def test_the_teacher_row_is_the_demonstrator_driving_as_sim_record_drives_it(table, tmp_path):
    from trackd.config import load_config
    from trackd.sim.generator import random_course
    from trackd.sim.record import record_demo
    from trackd.sim.session import sim_config

    demo = record_demo(random_course(401_000, 1.0), 401_000, sim_config(load_config(DEFAULT_CONFIG), policy="idle"),
                       tmp_path / "demo.tdlog")
    assert table["rows"]["demonstrator"]["1"]["per_set"][0] == int(demo.result.success)


def test_two_workers_give_the_same_table(table):
    again = run_hard_courses(DEFAULT_CONFIG, workers=2, say=lambda line: None, **SMALL)
    assert again["rows"] == table["rows"] and again["workers"] == 2


def test_the_block_is_spliced_into_the_page_and_kept_from_the_saved_file(table, tmp_path):
    page = tmp_path / "results.md"
    page.write_text("# Results\n\nintro\n")
    write_hard(table, tmp_path)
    text = page.read_text()
    assert text.startswith("# Results\n\nintro\n") and BEGIN in text and END in text
    assert "| 1 | demonstrator (the teacher) | " in text and "`random:401000` … `random:401000`" in text
    assert "Side by side: at 1 the shipped controllers deliver" in text
    write_hard(table, tmp_path)  # again: replaced, not added twice
    assert page.read_text().count(BEGIN) == 1
    assert load_hard(tmp_path) == json.loads((tmp_path / "results" / "hard-courses.json").read_text())
    assert "\n".join(hard_block(table)) in page.read_text()


def test_a_page_rendered_before_the_table_says_it_was_not_measured():
    assert hard_block(None)[1] == "Not measured yet: `make reproduce-hard` writes this table."


def test_a_damaged_table_file_is_one_line(tmp_path):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "hard-courses.json").write_text("{nope")
    with pytest.raises(InputError, match=r"hard-courses.json: not a hard-course table's JSON .*rerun make reproduce-hard"):
        load_hard(tmp_path)
    (tmp_path / "results" / "hard-courses.json").write_text('{"format": "other"}')
    with pytest.raises(InputError, match="not a hard-course table"):
        load_hard(tmp_path)
