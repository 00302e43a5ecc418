"""The transfer study (``make reproduce-transfer``) at a tiny size: its five comparisons under both
criteria, the same numbers whatever the number of workers, the same first corrections as the
pipeline's, and a results page in which it replaces only its own blocks."""

from __future__ import annotations

import dataclasses
import json

import pytest

from trackd.cli import main as trackd_main
from trackd.errors import InputError
from trackd.learn.dataset import read_run
from trackd_reproduction.pipeline import run_pipeline
from trackd_reproduction.results_doc import write_results
from trackd_reproduction.study_doc import splice_study
from trackd_reproduction.transfer_study import COMPARISONS, plan, run_study, write_study

from .test_pipeline_tiny import tiny


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    s = dataclasses.replace(tiny(root), study_hidden=4, study_steps=6)
    pipeline = run_pipeline(s, say=lambda line: None)
    one = run_study(dataclasses.replace(s, out=root / "study-1", docs=None), say=lambda line: None, workers=1)
    two = run_study(dataclasses.replace(s, out=root / "study-2", docs=None), say=lambda line: None, workers=2)
    return {"root": root, "settings": s, "pipeline": pipeline, "one": one, "two": two}


def test_every_comparison_runs_its_whole_budget_per_seed_under_both_criteria(runs):
    study = runs["one"]
    assert tuple(study["comparisons"]) == COMPARISONS
    assert study["settings"]["seeds"] == [0, 1] and study["model"]["hidden"] == 4
    for name, c in study["comparisons"].items():
        for curves in (c["scratch_curves"], c["transfer_curves"]):
            assert [[h["step"] for h in curve] for curve in curves] == [[3, 6]] * 2, name
        assert len(c["per_seed"]) == len(c["plateau"]["per_seed"]) == 2
        assert c["plateau"]["plateau"] == pytest.approx(c["scratch_history"][-1]["val_accuracy"])  # the later half of 2 points
        assert c["converged_within"] == 0.01
    held = [study["comparisons"][k] for k in ("topples", "pushes", "one-track")]
    # The held-out skills share one scratch (the whole combined demo), each has a base of its own.
    assert held[0]["scratch_curves"] == held[1]["scratch_curves"] == held[2]["scratch_curves"]
    jobs = study["jobs"]
    assert {f"base/without-{k}" for k in ("topples", "pushes", "one-track")} <= set(jobs)
    assert len(jobs) == len(plan([0, 1], ("topples", "pushes", "one-track"))) == 19
    assert study["comparisons"]["slip"]["source_val_accuracy"] == jobs["scratch/combined/0"]["val_accuracy"]
    assert study["comparisons"]["corrections"]["source_val_accuracy"] == jobs["transfer/slip/0"]["val_accuracy"]
    assert json.loads((runs["root"] / "study-1" / "transfer.json").read_text())["comparisons"] == study["comparisons"]


def test_the_numbers_do_not_depend_on_the_number_of_workers(runs):
    one, two = runs["one"], runs["two"]
    assert (one["workers"], two["workers"]) == (1, 2)
    assert one["comparisons"] == two["comparisons"]
    assert one["corrections"] == two["corrections"]
    assert {k: v["val_accuracy"] for k, v in one["jobs"].items()} == {k: v["val_accuracy"] for k, v in two["jobs"].items()}


def test_the_first_corrections_are_the_pipelines_first_round(runs):
    pipeline_round = runs["pipeline"]["corrections"]["rounds"][1]
    study = runs["one"]["corrections"]
    assert study["seeds"] == [runs["pipeline"]["corrections"]["seeds"][0]]
    assert (study["takeovers"], study["ticks"], study["corrected_ticks"]) == (
        pipeline_round["takeovers"], pipeline_round["ticks"], pipeline_round["corrected_ticks"])
    seed = study["seeds"][0]
    a = read_run(runs["root"] / "run" / "corrections" / f"corrections-s{seed}.tdlog")
    b = read_run(runs["root"] / "study-1" / "corrections" / f"corrections-s{seed}.tdlog")
    assert a.ticks and [(t.applied, t.source, list(t.obs)) for t in a.ticks] == [(t.applied, t.source, list(t.obs)) for t in b.ticks]


def without_blocks(text: str) -> str:
    """The page with each study block (its marks included) cut out."""
    out = []
    inside = False
    for line in text.splitlines():
        if line.startswith("<!-- transfer-study:") and ":begin" in line:
            inside = True
        if not inside:
            out.append(line)
        if line.startswith("<!-- transfer-study:") and ":end" in line:
            inside = False
    return "\n".join(out)


def test_the_page_gets_the_study_in_its_blocks_and_keeps_every_other_line(runs, tmp_path):
    docs = tmp_path / "docs"
    page = write_results(runs["pipeline"], docs)
    before = page.read_text()
    assert "has not been run for this page" in before
    write_study(runs["one"], docs)
    after = page.read_text()
    assert "has not been run" not in after and "Plateau" in after
    assert (docs / "results" / "transfer-4.png").stat().st_size > 0 and "results/transfer-4.png" in after
    assert without_blocks(after) == without_blocks(before)
    # The pipeline's own page, written afterwards, shows the same blocks from docs/results/transfer.json.
    assert write_results(runs["pipeline"], docs).read_text() == after
    # Each comparison's two ratios are on the page as the study computed them.
    for c in runs["one"]["comparisons"].values():
        for frac in (c["fraction"], c["plateau"]["fraction"]):
            assert ("not reached" if frac is None else f"{100 * frac:.0f}%") in after


def test_a_page_without_the_blocks_is_refused_in_one_line(runs, tmp_path):
    page = tmp_path / "results.md"
    page.write_text("# someone's own page\n")
    with pytest.raises(InputError, match="no '<!-- transfer-study:summary:begin") as err:
        splice_study(page, runs["one"])
    assert "\n" not in str(err.value) and "make reproduce" in str(err.value)
    assert page.read_text() == "# someone's own page\n"  # nothing written


def test_with_no_page_yet_the_study_writes_one_of_its_own(runs, tmp_path):
    write_study(runs["one"], tmp_path)
    text = (tmp_path / "results.md").read_text()
    assert text.startswith("# Results: transfer learning") and "Plateau" in text


@pytest.mark.parametrize("argv, message", [
    (["--workers", "2"], "--workers applies to --transfer and --hard-courses only"),
    (["--transfer", "--workers", "0"], "--workers must be positive"),
    (["--transfer", "--ship", "x"], "--transfer trains none to ship"),
    (["--transfer", "--steps", "0"], "--steps must be positive"),
    (["--transfer", "--paper-size"], "--paper-size and --transfer exclude each other"),
    (["--transfer", "--hard-courses"], "--transfer and --hard-courses are two runs: give one"),
    (["--hard-courses", "--ship", "x"], "--hard-courses trains none to ship"),
])
def test_cli_refuses_bad_study_options(argv, message, capsys, tmp_path):
    tiny = [] if "--paper-size" in argv else ["--tiny"]
    assert trackd_main(["reproduce", *tiny, "--out", str(tmp_path), *argv]) != 0
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_the_blocks_can_be_rewritten_from_a_saved_study(runs, tmp_path):
    from trackd_reproduction.results_doc import main

    write_results(runs["pipeline"], tmp_path)
    assert main(["--study", str(runs["root"] / "study-2" / "transfer.json"), str(tmp_path)]) == 0
    assert json.loads((tmp_path / "results" / "transfer.json").read_text())["workers"] == 2
    assert "2 worker processes" in (tmp_path / "results.md").read_text()


def test_with_transfer_hidden_and_steps_are_the_studys(tmp_path):
    import argparse

    from trackd_reproduction.command import add_arguments, settings_from

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    s = settings_from(parser.parse_args(["--transfer", "--hidden", "128", "--steps", "500"]))
    assert (s.study_hidden, s.study_steps) == (128, 500)
    assert (s.hidden, s.steps_mobility) == (64, 3000)  # the first corrections stay make reproduce's
    assert str(s.out) == "runs/reproduce-transfer"


@pytest.mark.parametrize("content", [b"{not json", b'{"format": "something else"}', b"\xff\xfe", b"[1, 2]"])
def test_a_damaged_study_file_is_one_line_and_the_page_is_kept(content, tmp_path, capsys):
    from trackd_reproduction.results_doc import main
    from trackd_reproduction.study_doc import load_study

    bad = tmp_path / "results" / "transfer.json"
    bad.parent.mkdir()
    bad.write_bytes(content)
    page = tmp_path / "results.md"
    page.write_text("kept\n")
    with pytest.raises(InputError, match="transfer.json: not a transfer study") as err:
        load_study(tmp_path)
    assert "\n" not in str(err.value) and "make reproduce-transfer" in str(err.value)
    assert main(["--study", str(bad), str(tmp_path)]) == 1
    out = capsys.readouterr().err
    assert len(out.strip().splitlines()) == 1 and "transfer.json" in out
    assert page.read_text() == "kept\n"


def test_a_damaged_results_file_is_one_line(tmp_path, capsys):
    from trackd_reproduction.results_doc import main

    bad = tmp_path / "results.json"
    bad.write_text('{"settings": ')
    assert main([str(bad), str(tmp_path)]) == 1
    out = capsys.readouterr().err
    assert len(out.strip().splitlines()) == 1 and "results.json: not a results.json" in out
    assert not (tmp_path / "results.md").exists()
