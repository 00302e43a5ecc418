"""The results page's teach-loop block says what the loops' own evaluation files say."""

from __future__ import annotations

import json

from trackd_reproduction.teach_loop_doc import BEGIN, END, block, load, main


def _eval(folder, tag, delivered, courses, failures="left-corridor 1"):
    (folder / f"eval-{tag}.txt").write_text(
        f"sim eval: {courses}/{courses} courses\npolicy mobility=lstm on {courses} courses\n"
        f"success rate: {100 * delivered / courses:.1f}% ({delivered}/{courses} delivered)\nfailures: {failures}\n")


def _loop(root, name, seed, levers, rounds):
    folder = root / f"{name}-{seed}"
    folder.mkdir()
    (folder / "levers.txt").write_text(levers + "\n")
    _eval(folder, "before-05", 20, 50)
    _eval(folder, "before-10", 11, 40)
    for k, (kept, delivered) in enumerate(rounds, 1):
        (folder / f"correct-{k}.log").write_text(
            f"closed loop: policies/x.npz delivered on 9 of 20 courses random:{seed + 800} … {seed + 819}\n"
            f"closed loop: step 900 (val accuracy 95.1%) delivered on {12 if kept else 8} of 20 courses\n"
            f"correct exit {0 if kept else 1}\n")
        if kept:
            _eval(folder, f"after-{k}-05", delivered, 50)
            _eval(folder, f"after-{k}-10", delivered - 10, 40)
    (folder / "done.txt").write_text("total 480 s\n")
    return folder


def test_the_block_pools_each_lever_setting_over_its_seed_sets_from_the_loops_own_files(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text("# Results\n\nkept text\n")
    a = _loop(tmp_path, "A", 1130000, "COURSE=random DIFFICULTY=0.5 MISTAKES=0 ROUNDS=1 CWP=0.5", [(True, 40)])
    _eval(a, "expert-05", 50, 50, "none")
    _eval(a, "expert-10", 40, 40, "none")
    b = _loop(tmp_path, "B", 1240000, "COURSE=random DIFFICULTY=0.5 MISTAKES=0 ROUNDS=2 CWP=0.5", [(True, 45), (False, 0)])
    c = _loop(tmp_path, "T", 1130000, "COURSE=teach DIFFICULTY=0.5 MISTAKES=0 ROUNDS=1 CWP=0.5", [(False, 0)])
    assert main([str(a), str(b), str(c), "--docs", str(docs)]) == 0
    page = (docs / "results.md").read_text()
    assert page.startswith("# Results\n\nkept text\n") and page.count(BEGIN) == 1 and page.count(END) == 1
    assert "| random courses | 1130000 | 20/50 / 11/40 | ✓ | 40/50 / 30/40 | — | — |" in page
    assert "| random courses | 1240000 | 20/50 / 11/40 | ✓✗ | 45/50 / 35/40 | refused: the one before kept | — |" in page
    assert "| teaching courses | 1130000 | 20/50 / 11/40 | ✗ | refused: the one before kept | — | — |" in page
    # Pooled: each loop's last kept controller (a refused round keeps the one before it).
    assert ("| random courses | 2 | 40/100 (40.0%) | 22/80 (27.5%) | 85/100 (85.0%) | 65/80 (81.2%) | 85/100 (85.0%) | "
            "65/80 (81.2%) |") in page
    assert ("| teaching courses | 1 | 20/50 (40.0%) | 11/40 (27.5%) | 20/50 (40.0%) | 11/40 (27.5%) | 20/50 (40.0%) | "
            "11/40 (27.5%) |") in page
    assert "50/50 and 40/40" in page
    saved = json.loads((docs / "results" / "teach-loop.json").read_text())
    assert load(docs) == saved and "\n".join(block(saved)) in page
    # Run again: the block is replaced, not added.
    assert main([str(a), "--docs", str(docs)]) == 0
    assert (docs / "results.md").read_text().count(BEGIN) == 1


def test_a_folder_that_is_no_teach_loop_is_one_line(tmp_path, capsys):
    assert main([str(tmp_path), "--docs", str(tmp_path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "no levers.txt, not a bench/teach_loop.sh folder" in err[0]
    assert block(None)[1].startswith("Not measured yet")


def test_each_lever_is_named_and_the_spp_evaluations_get_their_own_table(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text("# Results\n")
    d = _loop(tmp_path, "D", 1130000, "COURSE=random DIFFICULTY=0.3..1 MISTAKES=0.15 ROUNDS=1 CWP=0.5 RADIO=spp "
              "EVAL_DIFFICULTY=1 OBS_NOISE=0.2 CORRECT_DIFFICULTY=0.3..1", [(True, 44)])
    w = _loop(tmp_path, "A", 1240000, "COURSE=random DIFFICULTY=0.5 MISTAKES=0 ROUNDS=1 CWP=0.5 RADIO=direct", [(True, 46)])
    for tag, got in (("spp-before-05", 10), ("spp-before-10", 5), ("spp-after-1-05", 30), ("spp-after-1-10", 20)):
        _eval(w, tag, got, 50 if tag.endswith("05") else 40)
    assert main([str(d), str(w), "--docs", str(docs)]) == 0
    page = (docs / "results.md").read_text()
    assert ("| random courses, difficulty 0.3..1, mistakes 0.15, corrections at difficulty 0.3..1, scored at difficulty 1, "
            "observation noise 0.2, everything over the SPP link | 1130000 |") in page
    assert "| random courses | 1240000 | 20/50 / 11/40 | 10/50 / 5/40 | 46/50 / 36/40 | 30/50 / 20/40 |" in page
    assert ("Pooled, random courses: demos only over a wire 20/50 (40.0%) at 0.5, 11/40 (27.5%) at 1.0; over SPP 10/50 (20.0%) at 0.5, "
            "5/40 (12.5%) at 1.0; at the end over a wire 46/50 (92.0%) at 0.5, 36/40 (90.0%) at 1.0; over SPP 30/50 "
            "(60.0%) at 0.5, 20/40 (50.0%) at 1.0.") in page
    # A refused round: the controller at the end is the demos' own, over either link.
    r = _loop(tmp_path, "R", 1350000, "COURSE=random RADIO=direct", [(False, 0)])
    for tag, got in (("spp-before-05", 12), ("spp-before-10", 6)):
        _eval(r, tag, got, 50 if tag.endswith("05") else 40)
    assert main([str(r), "--docs", str(docs)]) == 0
    assert "| random courses | 1350000 | 20/50 / 11/40 | 12/50 / 6/40 | 20/50 / 11/40 | 12/50 / 6/40 |" in (docs / "results.md").read_text()


def test_a_damaged_levers_file_is_one_line(tmp_path, capsys):
    folder = _loop(tmp_path, "A", 1130000, "COURSE=random", [(True, 40)])
    (folder / "levers.txt").write_text("COURSE=random DIFFICULTY\n")
    assert main([str(folder), "--docs", str(tmp_path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "levers.txt: 'DIFFICULTY' is not KEY=VALUE" in err[0]
    (folder / "levers.txt").write_bytes(b"\xff\xfe=")
    assert main([str(folder), "--docs", str(tmp_path)]) == 2
    assert "cannot read it" in capsys.readouterr().err


def test_the_pooled_table_shows_the_first_round_and_the_last_kept_one(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text("# Results\n")
    a = _loop(tmp_path, "E", 1130000, "COURSE=random ROUNDS=2", [(True, 40), (True, 46)])
    b = _loop(tmp_path, "E", 1240000, "COURSE=random ROUNDS=2", [(False, 0), (True, 44)])
    assert main([str(a), str(b), "--docs", str(docs)]) == 0
    page = (docs / "results.md").read_text()
    # after round 1: 40 (kept) + 20 (refused: the demos' controller); at the end: 46 + 44
    assert ("| random courses | 2 | 40/100 (40.0%) | 22/80 (27.5%) | 60/100 (60.0%) | 41/80 (51.2%) | 90/100 (90.0%) | "
            "70/80 (87.5%) |") in page
