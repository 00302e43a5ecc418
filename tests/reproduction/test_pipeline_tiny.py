"""The reproduction's wiring end to end at a tiny size: every stage runs, its artefacts are what the
next stage and the docs need, and bad settings are refused with one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from trackd.cli import main as trackd_main
from trackd.config import load_config
from trackd.errors import UsageError
from trackd.inference.policyfile import load_policy_file
from trackd.plugins import get_host
from trackd_reproduction.pipeline import run_pipeline
from trackd_reproduction.stages import PipelineSettings


def tiny(tmp_path: Path, **extra) -> PipelineSettings:
    return PipelineSettings(out=tmp_path / "run", hidden=4, manipulation_hidden=4, steps_mobility=6, steps_manipulation=4, val_every=3,
                            eval_courses=2, ablation_courses=1, train_seeds=(1,), demo_tries=1, ship=tmp_path / "ship",
                            door_demos=1, correction_rounds=2, correction_courses=1, steps_correction=4, selection_courses=1,
                            steps_held_out=6, transfer_seeds=2,
                            docs=tmp_path / "docs", **extra)


@pytest.mark.timeout(120)
def test_tiny_pipeline_runs_every_stage_and_writes_the_results_page(tmp_path, monkeypatch):
    # From a directory that is not a checkout: nothing may be read relative to it, and nothing is
    # written but where the settings say.
    monkeypatch.chdir(tmp_path)
    lines: list[str] = []
    res = run_pipeline(tiny(tmp_path), say=lines.append)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["docs", "run", "ship"]
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["evaluation"]["courses"] == 2
    assert set(saved["ablations"]) >= {"windowed", "implicit", "single", "before_new_skill", "stock_expert"}
    # Trimming and merging happened at idle states, through trackd learn edit's functions.
    assert any("merged at idle states" in op for op in res["edits"]["combined-1.tdlog"])
    # The exported controllers are policy files the lstm plugin accepts for the config's modes.
    host = get_host()
    for mode in ("mobility", "manipulation"):
        pf = load_policy_file(tmp_path / "ship" / f"{mode}.npz")
        assert pf.mode == mode and pf.classes == host.primitives().num_classes
    # Evaluation courses are disjoint from every demonstration's seed.
    ev = res["evaluation"]
    seeds = {int(r["seed"]) for r in ev["runs"]}
    assert not seeds & set(ev["demo_seeds"])
    # Corrections ran on courses of their own, and so did the selection of the shipped round.
    co = saved["corrections"]
    assert [r["round"] for r in co["rounds"]] == [0, 1, 2] and co["best_round"] in (0, 1, 2)
    assert co["rounds"][1]["ticks"] > 0 and co["rounds"][2]["ticks"] > 0
    assert len(set(co["seeds"])) == len(co["seeds"]) == 2  # one fresh course per round
    assert co["transfer_vs_scratch"]["steps_budget"] == {"scratch": 6, "transfer": 4}
    # The controller the corrections start from, and round 1's, are the first seed's transfer runs
    # of their comparisons (each over its whole budget), not trainings of their own.
    assert saved["training"]["mobility-transfer"]["steps"] == 6 and saved["training"]["mobility-transfer"]["stopped"] == "steps"
    for name in ("mobility-transfer", "mobility-c1"):
        provenance = load_policy_file(tmp_path / "run" / "policies" / f"{name}.npz").meta["provenance"]
        assert provenance["transfer"] is True and provenance["seed"] == 0
    assert load_policy_file(tmp_path / "run" / "policies" / "mobility-c1.npz").meta["provenance"]["steps"] == 4
    assert not any("the controller the corrections start from" in line for line in lines)
    assert not seeds & (set(co["seeds"]) | set(co["selection_seeds"]))
    # Each short skill demo was held out of a base controller of its own, then learned by transfer,
    # against the controller trained from scratch on the same combined windows.
    # Every comparison averaged two seeds' curves, each trained for its whole budget.
    assert saved["transfer"]["seeds"] == 2 and len(saved["transfer"]["per_seed"]) == 2
    assert [h["step"] for h in saved["transfer"]["scratch_history"]][-1] == 6
    held = saved["transfer_by_skill"]
    assert set(held["skills"]) == {"topples", "pushes", "one-track"}
    for skill, result in held["skills"].items():
        assert [h["step"] for h in result["transfer_history"]] == [3, 6]
        assert (tmp_path / "run" / "edited" / f"without-{skill}-1.tdlog").exists()
        merged = next(op for op in result["edits"][f"without-{skill}-1.tdlog"] if op.startswith("merged"))
        assert f"demo-{skill}-" not in merged and "demo-mobility-" in merged
    page = (tmp_path / "docs" / "results.md").read_text()
    assert "held out" in page
    for figure in res["figures"].values():
        assert (tmp_path / "docs" / "results" / figure).stat().st_size > 0
        assert f"results/{figure}" in page
    assert "93.58%" in page and "95.37%" in page
    assert "## Corrections" in page
    # No hard-course table in this folder yet: the block is there, saying how to measure it.
    assert "## Hard courses: the shipped controllers beside their teacher and the expert" in page
    assert "Not measured yet: `make reproduce-hard` writes this table." in page
    assert any("evaluate" in line for line in lines)


def test_evaluation_seeds_that_overlap_the_demos_are_refused(tmp_path):
    with pytest.raises(UsageError, match="used for demonstrations"):
        run_pipeline(tiny(tmp_path, eval_seed=0), say=lambda line: None)


def test_evaluation_seeds_that_overlap_the_corrections_are_refused(tmp_path):
    with pytest.raises(UsageError, match="corrections"):
        run_pipeline(tiny(tmp_path, eval_seed=PipelineSettings().correction_seed), say=lambda line: None)


def test_cli_refuses_contradictory_sizes(capsys):
    assert trackd_main(["reproduce", "--paper-size", "--tiny", "--out", "/nonexistent"]) != 0
    assert "--paper-size and --tiny" in capsys.readouterr().err


def test_cli_refuses_a_missing_config(tmp_path, capsys):
    assert trackd_main(["reproduce", "--tiny", "--out", str(tmp_path), "--config", str(tmp_path / "none.toml")]) != 0
    assert "none.toml" in capsys.readouterr().err


def test_learned_config_is_valid_for_the_plugins():
    host = get_host()
    config = load_config("etc/trackd-sim-learned.toml", host)
    assert config.teleop.source == ""
    assert {slot.plugin for slot in config.policies.values()} == {"lstm"}
    assert config.mission.options["manipulation_s"] >= PipelineSettings().windows["manipulation"] / config.tick.rate_hz + 5.0
