"""The paper's three claims as ablations, each against the configuration the daemon ships.

1. Explicit window of m observations (the shipped mobility controller) vs an LSTM fed one
   observation per tick with its state carried (:mod:`trackd_reproduction.implicit`).
2. Two controllers + the state machine vs one controller whose window (``single_window``) is
   long enough for the 5 s delivery, under the ``mobility-only`` mission; its demos are recorded
   under that mission, so they hold no mode switches.
3. Transfer learning vs from scratch, steps to the same validation accuracy: in the pipeline itself
   for the new skill (slip), and by :func:`held_out_transfer` for each of the paper's three short
   skill demos, held out of a base controller and then learned by transfer (the paper's setting:
   a controller trained on the original demos, transferred to an edited demo with a new skill).

Also evaluated on the same courses: the mobility controller before it learned the new skill (slip),
and one trained on the same demos driven by the simulator's stock scripted expert (which uses
ground truth no policy observes: why the reproduction's demonstrator differs).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trackd.config import Config


def run_ablations(s: Any, st: Any, config: Config, main_config: Config, two: Any, combined: Any, with_new: Any,
                  val_new: list[Any], base: dict[str, Any], table: Any, host: Any,
                  transfer: dict[str, Any] | None = None) -> dict[str, Any]:
    from trackd.learn.dataset import read_run
    from trackd_reproduction import demos as demo_stage
    from trackd_reproduction.courses import SKILLS
    from trackd_reproduction.implicit import StatefulLstmPolicy, sequences, train_implicit
    from trackd_reproduction.stages import evaluation, fit, learned_config, train_settings, windows_of

    n, seed, d = s.ablation_courses, s.eval_seed, s.difficulty
    out: dict[str, Any] = {"courses": n, "first_course": f"random:{seed}:{d:g}"}
    m = s.windows["mobility"]

    # The shipped configuration on the ablation courses (the first n of the main evaluation).
    out["windowed"] = st.run(f"ablation: shipped configuration on {n} courses", lambda: evaluation(
        main_config, n, seed, d, host))
    manipulation = Path(main_config.policies["manipulation"].options["model"])
    if transfer is not None:
        # The same controller before the operator's corrections: what the demos alone teach, the
        # fair match for the ablations below (none of them gets corrections).
        demos_only = learned_config(config, {"mobility": Path(transfer["policy"]), "manipulation": manipulation})
        out["demos_only"] = st.run(f"ablation: explicit window, demos only, on {n} courses", lambda: evaluation(
            demos_only, n, seed, d, host))
        out["demos_only"]["val_accuracy"] = transfer["val_accuracy"]

    implicit = st.run("ablation: train the implicit-memory LSTM (one observation per tick)", lambda: train_implicit(
        sequences([e.run for e in with_new], "mobility"), sequences(val_new, "mobility"), classes=table.num_classes,
        hidden=s.hidden, layers=s.layers, steps=s.steps_mobility, batch=max(8, s.batch // 4), lr=s.lr, seed=s.seed,
        val_every=s.val_every, skip=m - 1, clip_grad_norm=s.clip_grad_norm))
    weights = implicit["weights"]
    out["implicit"] = st.run(f"ablation: implicit-memory LSTM on {n} courses", lambda: evaluation(
        main_config, n, seed, d, host, overrides=lambda: {"mobility": StatefulLstmPolicy(weights)}))
    out["implicit"]["training"] = {k: v for k, v in implicit.items() if k != "weights"}

    single_cfg = demo_stage.single_controller_config(config)
    w = s.single_window
    kinds = ("mobility", *SKILLS, "manipulation", "slip")
    single_demos = st.run("ablation: record the demos under one controller (no state machine)", lambda: demo_stage.record_set(
        single_cfg, {"mobility": w}, s.out / "demos-single", kinds, train_seeds=s.train_seeds, val_seeds=s.val_seeds,
        mistakes=s.mistakes, host=host, doors=s.door_demos))
    merged = st.run("ablation: trim and merge the single-controller demos", lambda: demo_stage.merge_each(
        single_demos, lambda g: g.of(["slip"]) + demo_stage.mobility_order(g) + g.of(["manipulation"]), table,
        s.out / "edited", "single"))
    val_single = [read_run(x.path) for x in single_demos.val]
    single = st.run(f"ablation: train one controller with m = {w}", lambda: fit(
        "single", windows_of([e.run for e in merged] + demo_stage.door_runs(single_demos), "mobility", w, table), windows_of(val_single, "mobility", w, table),
        train_settings(s, s.steps_mobility), s.out, table))
    single_run_cfg = learned_config(single_cfg, {"mobility": Path(single["policy"])})
    out["single"] = st.run(f"ablation: one controller on {n} courses", lambda: evaluation(
        single_run_cfg, n, seed, d, host))
    out["single"]["training"] = {k: v for k, v in single.items() if k not in ("weights", "history")}
    out["single"]["demo_seeds"] = single_demos.seeds()

    stock = st.run("ablation: record the same demos with the simulator's stock expert", lambda: demo_stage.record_set(
        config, s.windows, s.out / "demos-stock", kinds, train_seeds=s.train_seeds, val_seeds=s.val_seeds,
        mistakes=s.mistakes, host=host, stock=True, doors=s.door_demos))
    stock_merged = st.run("ablation: trim and merge the stock expert's demos", lambda: demo_stage.merge_each(
        stock, lambda g: g.of(["slip"]) + demo_stage.mobility_order(g), table, s.out / "edited", "stock"))
    stock_val = [read_run(x.path) for x in stock.of(("mobility", *SKILLS, "slip"), "val")]
    stock_fit = st.run("ablation: train the mobility controller on the stock expert's demos", lambda: fit(
        "mobility-stock", windows_of([e.run for e in stock_merged] + demo_stage.door_runs(stock), "mobility", m, table), windows_of(stock_val, "mobility", m, table),
        train_settings(s, s.steps_mobility), s.out, table))
    stock_cfg = learned_config(config, {"mobility": Path(stock_fit["policy"]), "manipulation": manipulation})
    out["stock_expert"] = st.run(f"ablation: stock-expert controller on {n} courses", lambda: evaluation(
        stock_cfg, n, seed, d, host))
    out["stock_expert"]["training"] = {k: v for k, v in stock_fit.items() if k not in ("weights", "history")}

    before = learned_config(config, {"mobility": Path(base["policy"]), "manipulation": manipulation})
    out["before_new_skill"] = st.run(f"ablation: mobility controller before the new skill on {n} courses", lambda: evaluation(
        before, n, seed, d, host))
    return out


def held_out_transfer(s: Any, st: Any, two: Any, train_set: Any, val_set: Any, doors: list[Any], table: Any) -> dict[str, Any]:
    """For each short skill demo: a base controller trained on the combined demos without it, then
    transfer learning on the combined demos with it (``train_set`` / ``val_set``), against training
    on them from scratch; both once per comparison seed, for ``steps_held_out`` steps."""
    from trackd.learn.dataset import read_run
    from trackd.learn.transfer import converged_steps, seeded_curves
    from trackd_reproduction import demos as demo_stage
    from trackd_reproduction.courses import SKILLS
    from trackd_reproduction.stages import comparison_seeds, fit, train_settings, windows_of

    m, seeds = s.windows["mobility"], comparison_seeds(s)
    compare = train_settings(s, s.steps_held_out)
    scratch = st.run(f"transfer, skills held out: the combined demo from scratch, {len(seeds)} seeds", lambda: seeded_curves(
        train_set, val_set, compare, seeds))
    out: dict[str, Any] = {"skills": {}}
    for skill in SKILLS:
        others = tuple(k for k in SKILLS if k != skill)
        merged = st.run(f"transfer, {skill} held out: trim and merge the combined demo without it", lambda: demo_stage.merge_each(
            two, lambda g: demo_stage.mobility_order(g, others), table, s.out / "edited", f"without-{skill}"))
        val_without = [read_run(d.path) for d in two.of(("mobility", *others), "val")]
        base = st.run(f"transfer, {skill} held out: train the base controller", lambda: fit(
            f"mobility-without-{skill}", windows_of([e.run for e in merged] + doors, "mobility", m, table),
            windows_of(val_without, "mobility", m, table), train_settings(s, s.steps_mobility), s.out, table))
        transfer = st.run(f"transfer, {skill} held out: learn it by transfer learning, {len(seeds)} seeds",
                          lambda: seeded_curves(train_set, val_set, compare, seeds, base["weights"]))
        out["skills"][skill] = {**converged_steps(scratch, transfer, s.converged_within),
                                "base_val_accuracy": base["val_accuracy"],
                                "edits": {e.path.name: e.operations for e in merged}}
    fractions = [v["fraction"] for v in out["skills"].values()]
    out["worst_fraction"] = None if any(f is None for f in fractions) else max(fractions)
    return out
