"""Transfer vs scratch over several seeds: mean curves, the convergence step of each, the spread."""

import pytest

from trackd.learn.train import TrainSettings, train
from trackd.learn.transfer import converged_steps, mean_curve, plateau, plateau_steps, seeded_curves, steps_to_reach

from .test_train import SMALL, sets


def curve(*points):
    return [{"step": s, "val_accuracy": a} for s, a in points]


def test_mean_curve_averages_the_steps_every_curve_was_validated_at():
    a = curve((10, 0.5), (20, 0.7), (30, 0.9))
    b = curve((10, 0.7), (20, 0.9))  # stopped earlier
    assert mean_curve([a, b]) == curve((10, 0.6), (20, pytest.approx(0.8)))
    assert mean_curve([]) == []


def test_converged_steps_compares_the_means_not_one_lucky_seed():
    # Seed 0 of scratch spikes early to its best; on average scratch converges late and transfer early.
    scratch = [curve((100, 0.95), (200, 0.80), (300, 0.90), (400, 0.94)),
               curve((100, 0.70), (200, 0.85), (300, 0.92), (400, 0.94))]
    transfer = [curve((100, 0.93), (200, 0.94), (300, 0.93), (400, 0.94)),
                curve((100, 0.91), (200, 0.93), (300, 0.94), (400, 0.93))]
    r = converged_steps(scratch, transfer, within=0.01)
    assert r["best_scratch"] == pytest.approx(0.94)  # mean at step 400
    assert (r["steps_scratch"], r["steps_transfer"]) == (400, 200)
    assert r["fraction"] == 0.5 and r["seeds"] == 2
    # Alone, seed 0 would say transfer is slower (its scratch peaked at step 100).
    assert r["per_seed"] == [2.0, 0.5]
    assert r["strict"]["steps_scratch"] == 400 and r["strict"]["steps_transfer"] is None  # mean peaks at 93.5%


def test_plateau_is_the_mean_of_the_later_half_of_a_curve():
    assert plateau(curve((100, 0.5), (200, 0.8), (300, 0.9), (400, 0.7))) == pytest.approx(0.8)
    # An odd number of points: the middle one counts as later.
    assert plateau(curve((100, 0.2), (200, 0.6), (300, 1.0))) == pytest.approx(0.8)
    assert plateau([]) is None


def test_plateau_steps_compares_the_means_against_scratchs_plateau():
    # Scratch's mean curve: 0.6, 0.85, 0.90, 0.92 -> plateau 0.91, first reached at step 400.
    scratch = [curve((100, 0.5), (200, 0.8), (300, 0.92), (400, 0.92)),
               curve((100, 0.7), (200, 0.9), (300, 0.88), (400, 0.92))]
    # Transfer's mean: 0.90, 0.915, ... -> reaches 0.91 at step 200.
    transfer = [curve((100, 0.90), (200, 0.92), (300, 0.9), (400, 0.93)),
                curve((100, 0.90), (200, 0.91), (300, 0.9), (400, 0.93))]
    r = plateau_steps(scratch, transfer)
    assert r["plateau"] == pytest.approx(0.91)
    assert (r["steps_scratch"], r["steps_transfer"], r["fraction"]) == (400, 200, 0.5)
    # Each seed against its own plateau: seed 0's is 0.92 (scratch step 300, transfer 200);
    # seed 1's is 0.90 (scratch step 200, transfer 100).
    assert r["per_seed"] == [pytest.approx(2 / 3), 0.5]
    assert r["seeds"] == 2


def test_a_transfer_curve_below_the_plateau_has_no_fraction():
    scratch = [curve((100, 0.5), (200, 0.9), (300, 0.9), (400, 0.9))]
    transfer = [curve((100, 0.6), (200, 0.7), (300, 0.8), (400, 0.85))]
    r = plateau_steps(scratch, transfer)
    assert r["steps_scratch"] == 200 and r["steps_transfer"] is None and r["fraction"] is None
    assert r["per_seed"] == [None]


def test_a_level_never_reached_has_no_fraction():
    r = steps_to_reach(curve((10, 0.9)), curve((10, 0.5)), 0.8)
    assert r == {"target_accuracy": 0.8, "steps_scratch": 10, "steps_transfer": None, "fraction": None}


def test_seeded_curves_run_every_step_one_training_per_seed():
    tr, va = sets()
    # patience 1 would stop a plain training after two evaluations; a comparison runs its budget.
    settings = TrainSettings(steps=40, **{**SMALL, "patience": 1})
    curves = seeded_curves(tr, va, settings, [0, 1])
    assert [[h["step"] for h in c] for c in curves] == [[10, 20, 30, 40]] * 2
    assert curves[0] != curves[1]
    again = seeded_curves(tr, va, settings, [0])
    assert again[0] == curves[0]  # seeded: the same seed gives the same curve
    source = train(tr, va, TrainSettings(steps=40, **SMALL)).net.to_weights()
    assert seeded_curves(tr, va, settings, [0], source)[0] != curves[0]
