"""`trackd learn train` with no tuning trains as the reproduction trains its shipped controllers."""

from __future__ import annotations

import dataclasses

from trackd.cli import build_parser
from trackd.cli.learn_options import DEFAULT_EVAL_SEED, TOP_K, TRAIN_DEFAULTS, train_settings
from trackd.learn.train import TrainSettings
from trackd.sim import scoring
from trackd_reproduction.pipeline import PipelineSettings
from trackd_reproduction.pipeline import train_settings as pipeline_train_settings


def _cli_settings(*extra: str) -> TrainSettings:
    args = build_parser().parse_args(["learn", "train", "run.tdlog", *extra])
    return train_settings(args)


def test_the_cli_defaults_are_the_train_settings_defaults():
    assert _cli_settings() == TrainSettings()
    defaults = TrainSettings()
    assert {k: getattr(defaults, k) for k in TRAIN_DEFAULTS} == TRAIN_DEFAULTS


def test_the_pipeline_trains_its_mobility_controller_with_the_defaults():
    s = PipelineSettings()
    assert pipeline_train_settings(s, s.steps_mobility) == TrainSettings()


def test_the_pipeline_settings_name_the_same_values():
    s, t = PipelineSettings(), TrainSettings()
    for name in ("hidden", "layers", "batch", "lr", "schedule", "class_weight_power", "clip_grad_norm", "val_every",
                 "patience", "threads"):
        assert getattr(s, name) == getattr(t, name), name
    assert s.steps_mobility == t.steps


def test_the_cli_options_change_the_settings():
    changed = _cli_settings("--steps", "10", "--class-weight-power", "1", "--threads", "0", "--clip-grad-norm", "0",
                            "--obs-noise", "0.2")
    assert dataclasses.replace(TrainSettings(), steps=10, class_weight_power=1.0, threads=None,
                               clip_grad_norm=None, obs_noise=0.2) == changed


def test_the_closed_loop_constants_match_the_cli():
    assert (TOP_K, DEFAULT_EVAL_SEED) == (scoring.TOP_K, scoring.DEFAULT_EVAL_SEED)
