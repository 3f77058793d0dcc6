"""recon.budget: choosing a configuration by quality or time budget from a speed-accuracy front."""
import json

import pytest

from recon import budget as b
from recon.bench import REFERENCE_PIXELS


def _p(label, psnr, s, model=None, cons=None, method=None, anytime=False):
    return b.Point(label, method or ("cf-hqs" if model else "min-norm"), model, 1 if model else None, cons,
                   1 if anytime else None, anytime, psnr, s)


# a synthetic front: time per reference light field, PSNR rising
FRONT = [_p("fast", 10.0, 0.1), _p("a", 30.5, 5.0, "m"), _p("b", 32.0, 8.0, "m"), _p("c", 32.6, 20.0, "m"),
         _p("d", 33.2, 80.0, "m")]


def test_quality_levels_are_ordered_and_as_defined():
    q = {name: b.choose_quality(FRONT, name) for name in b.QUALITIES}
    assert q["best"].label == "d"
    assert q["draft"].label == "a"             # no learned point within 1 s: the fastest within 3 dB of 33.2
    assert q["standard"].label == "b"          # the knee between a and d
    t = [q[n].seconds_per_lf for n in b.QUALITIES]
    p = [q[n].psnr for n in b.QUALITIES]
    assert t == sorted(t) and p == sorted(p)
    assert b.choose_quality(FRONT, "draft", draft_db=0.1).label == "d"
    # a learned configuration within 1 s per light field on this machine is the draft (a preview), and
    # the most accurate such one; standard and best do not move
    rung = [_p("r1", 20.0, 0.5, "draft"), _p("r2", 21.0, 0.9, "draft")]
    q = {name: b.choose_quality(rung + FRONT, name) for name in b.QUALITIES}
    assert (q["draft"].label, q["standard"].label, q["best"].label) == ("r2", "b", "d")
    assert b.choose_quality(rung + FRONT, "draft", factor=1.5).label == "r1"      # 0.9 s x 1.5 > 1 s
    assert b.choose_quality(rung + FRONT, "draft", factor=3.0).label == "a"       # none fits: as before
    assert b.choose_quality([_p("fast", 10.0, 0.1)] + FRONT[1:], "draft").label == "a"   # min-norm is no preview
    with pytest.raises(b.BudgetError):
        b.choose_quality([], "best")


def test_budget_picks_the_most_accurate_that_fits_and_refuses_when_none_does():
    ref = REFERENCE_PIXELS
    assert b.choose_budget(FRONT, 10.0, ref).label == "b"
    assert b.choose_budget(FRONT, 10.0, ref // 2).label == "c"          # half the pixels: 10 s > 20 s / 2
    assert b.choose_budget(FRONT, 10.0, ref, factor=2.0).label == "a"   # a machine twice as slow
    assert b.choose_budget(FRONT, 1000.0, ref).label == "d"
    with pytest.raises(b.BudgetError, match="nothing fits.*fast.*0.1 s"):
        b.choose_budget(FRONT, 0.05, ref)
    assert b.expected_seconds(FRONT[1], ref // 5, 3.0) == pytest.approx(3.0)


def test_front_drops_dominated_points():
    pts = FRONT + [_p("slow and worse", 31.0, 50.0, "m")]
    assert [p.label for p in b.front(pts)] == [p.label for p in FRONT]


def test_the_domain_check_keeps_noiseless_models_and_projections_out_unless_it_chose_them():
    noiseless = {"cf-hqs-n1", "cf-hqs-n3-noiseless", "other-noiseless-recipe"}.__contains__
    pts = [_p("robust", 30, 5, "cf-hqs-n3"), _p("robust +cons", 30.1, 5.5, "cf-hqs-n3", cons=5),
           _p("noiseless", 35, 9, "cf-hqs-n3-noiseless"), _p("n2", 29, 4, "cf-hqs-n2"),
           _p("other", 36, 9, "other-noiseless-recipe"), _p("tv", 20, 60, method="hqs-tv")]
    robust = [p.label for p in pts if b.domain_filter("cf-hqs-n3", 3, noiseless)(p)]
    assert robust == ["robust", "n2", "tv"]
    quiet = [p.label for p in pts if b.domain_filter("cf-hqs-n3-noiseless", 3, noiseless)(p)]
    assert quiet == ["robust", "robust +cons", "noiseless", "n2", "tv"]
    assert b.model_allowed("cf-hqs-n1", "cf-hqs-n1", 1, noiseless)        # the robust default, whatever its recipe
    assert b.choose_quality(b.front(pts, b.domain_filter("cf-hqs-n3", 3, noiseless)), "best").label == "robust"


def test_anytime_points_stay_off_unless_the_card_says_anytime_loss():
    pts = [_p("k=3", 31, 3, "cf-hqs-n3", anytime=True)]
    assert not b.domain_filter("cf-hqs-n3", 3, lambda m: False)(pts[0])


def test_points_read_the_validation_scene_of_a_bench_table(tmp_path):
    rows = b.read_front(b.SHIPPED_FRONT)
    pts = b.points(rows, 3)
    assert pts and {p.scene for p in pts} == {"Begonia"}
    j = tmp_path / "bench.json"
    j.write_text(json.dumps({"results": [dict(r, scene="dead leaves 1") for r in rows if r["n_shots"] == "3"]}))
    assert {p.scene for p in b.points(b.read_front(j), 3)} == {"dead leaves 1"}   # the only scene there
    assert b.points(b.read_front(j), 1) == []
    with pytest.raises(b.BudgetError, match="no such front"):
        b.read_front(tmp_path / "none.json")


def test_verdict_warns_outside_twice():
    assert b.verdict(1.5, 1.0) is None and b.verdict(0.6, 1.0) is None
    assert "outside 2x" in b.verdict(2.5, 1.0) and b.verdict(0.4, 1.0)


def test_cli_quality_draft_and_budget_on_a_tiny_session(tmp_path, capsys, monkeypatch):
    from lfcam.cli import main

    monkeypatch.setenv("LFCAM_FRONT", str(tmp_path / "none.json"))      # no saved front: the shipped one

    s = tmp_path / "s"
    assert main(["simulate", "dead-leaves:0:32x40", "--shots", "3", "--out", str(s)]) == 0
    cal = str(s / "truth" / "calibration.npz")
    capsys.readouterr()
    assert main(["reconstruct", str(s), "--calibration", cal, "--quality", "standard", "--out", str(tmp_path / "r"),
                 "--no-progress", "--format", "npz"]) == 0
    out = capsys.readouterr()
    assert "--quality standard: cf-hqs-n3" in out.err and "dB on validation (Begonia, N = 3)" in out.err
    assert "measured" in out.out and (tmp_path / "r" / "lightfield.npz").is_file()
    # the shipped front read as this machine's own (no timing probe): the draft rung within 1 s
    assert main(["reconstruct", str(s), "--calibration", cal, "--quality", "draft", "--front", str(b.SHIPPED_FRONT),
                 "--out", str(tmp_path / "rd"), "--no-progress", "--format", "npz"]) == 0
    out = capsys.readouterr()
    assert "--quality draft: draft-n3" in out.err and "dB on validation (Begonia, N = 3)" in out.err
    assert "measured" in out.out and (tmp_path / "r" / "lightfield.npz").is_file()
    assert main(["reconstruct", str(s), "--calibration", cal, "--budget", "1e-6", "--out",
                 str(tmp_path / "r2")]) == 2
    assert "nothing fits" in capsys.readouterr().err and not (tmp_path / "r2").exists()
    assert main(["reconstruct", str(s), "--calibration", cal, "--quality", "best", "--model", "cf-hqs-n3",
                 "--out", str(tmp_path / "r3")]) == 2
    assert main(["reconstruct", str(s), "--calibration", cal, "--quality", "best", "--method", "hqs-tv",
                 "--out", str(tmp_path / "r3")]) == 2
    assert "leave --method" in capsys.readouterr().err


def test_plan_from_a_saved_front_uses_its_times_unscaled_and_an_adapted_model_stands_in(tmp_path):
    rows = [r for r in b.read_front(b.SHIPPED_FRONT) if r["scene"] == "Begonia"]
    j = tmp_path / "bench.json"
    j.write_text(json.dumps({"results": rows}))
    unknowns = 5 * 5 * 96 * 128
    pl = b.plan(3, unknowns, None, 3.0, j, "cf-hqs-n3", "robust", probe=False)
    assert str(j) in pl.source and pl.point.model in ("cf-hqs-n3", "cf-hqs-n2")
    assert pl.expected_s == pytest.approx(pl.point.seconds_per_lf * unknowns / REFERENCE_PIXELS)
    assert pl.expected_s <= 3.0 and not pl.point.consistency_steps
    (tmp_path / "cam").mkdir()                   # an adapted model: its card (weights not read here)
    (tmp_path / "cam" / "model.json").write_text((b.SHIPPED_FRONT.parent / "cf-hqs-n3.json").read_text())
    (tmp_path / "cam" / "model.safetensors").write_bytes(b"")
    adapted = str(tmp_path / "cam" / "model.safetensors")
    best = b.plan(3, unknowns, "best", None, j, adapted, "adapted", probe=False).point
    assert best.model == adapted and "cam (adapted)" in best.label


def test_bench_save_front_is_the_front_reconstruct_then_uses(tmp_path, monkeypatch, capsys):
    from lfcam.cli import main

    saved = tmp_path / "cache" / "bench.json"
    monkeypatch.setenv("LFCAM_FRONT", str(saved))
    assert main(["bench", "dead-leaves:2", "--shots", "1", "--quick", "--size", "32x40", "--threads", "1",
                 "--methods", "min-norm,cf-hqs", "--no-progress", "--out", str(tmp_path / "b"), "--save-front"]) == 0
    assert saved.read_text() == (tmp_path / "b" / "bench.json").read_text()
    pl = b.plan(1, 5 * 5 * 32 * 40, "best", None, None, "cf-hqs-n1", "robust", probe=False)
    assert str(saved) in pl.source and pl.point.scene == "dead leaves 2"
    pl = b.plan(3, 5 * 5 * 32 * 40, "best", None, None, "cf-hqs-n3", "robust", probe=False)
    assert "shipped front" in pl.source and "has no N = 3" in pl.source       # falls back for another N
    with pytest.raises(b.BudgetError, match="N = 5"):
        b.plan(5, 1000, "best", None, None, None, "", probe=False)


def test_a_plan_restricted_to_hqs_tv_where_the_domain_check_chose_it(tmp_path, monkeypatch):
    monkeypatch.setenv("LFCAM_FRONT", str(tmp_path / "none.json"))       # the shipped front
    for q in ("draft", "standard", "best"):
        pl = b.plan(3, 5 * 5 * 64 * 64, q, None, None, None, "hqs-tv: noise", probe=False, method="hqs-tv")
        assert pl.point.method == "hqs-tv" and pl.point.model is None
    assert b.plan(3, 5 * 5 * 64 * 64, "best", None, None, "cf-hqs-n3", "robust", probe=False).point.method != "hqs-tv"


def test_the_shipped_draft_rung_at_n3_is_on_the_front_and_is_the_draft():

    from recon.domain import model_domain

    pts = b.points(b.read_front(b.SHIPPED_FRONT), 3)
    rung = next(p for p in pts if p.label == "draft-n3 ×1")
    tv = [p for p in pts if p.method == "hqs-tv"]
    # what standard and best were before the draft rung was shipped (docs/benchmarks.md)
    before = {"cf-hqs-n3": ("cf-hqs-n3 ×1", "cf-hqs-n3 ×8"),                          # shots with noise
              "cf-hqs-n3-noiseless": ("cf-hqs-n3-noiseless ×1", "cf-hqs-n3-noiseless ×8 +cons")}   # noiseless
    for chosen, (standard, best) in before.items():
        allowed = b.domain_filter(chosen, 3, lambda m: model_domain(m).noiseless)
        fr = b.front(pts, allowed)
        # faster than hqs-tv and every other learned ×1, better than min-norm: the rung is on the front
        # (its output, or its anytime iterate k = 1 where that beats it: its card says anytime_loss)
        assert any(p.model == "draft-n3" for p in fr) and all(rung.seconds_per_lf < p.seconds_per_lf for p in tv)
        assert all(rung.seconds_per_lf < p.seconds_per_lf for p in pts if p.model and p.model != "draft-n3"
                   and p.self_ensemble == 1 and not p.anytime)
        assert rung.psnr > next(p for p in pts if p.method == "min-norm").psnr
        q = {name: b.choose_quality(fr, name) for name in b.QUALITIES}
        assert (q["standard"].label, q["best"].label) == (standard, best)
        # the draft is the most accurate learned point within 1 s per light field: a draft-n3 point
        quick = [p for p in fr if p.method in b.LEARNED_METHODS and p.seconds_per_lf <= b.DRAFT_SECONDS]
        assert q["draft"].model == "draft-n3" and q["draft"].psnr == max(p.psnr for p in quick)
        assert q["draft"].seconds_per_lf < q["standard"].seconds_per_lf < q["best"].seconds_per_lf


def test_the_shipped_draft_rung_at_n1_is_the_draft_where_it_is_the_most_accurate_learned_point_within_1s(
        tmp_path, capsys, monkeypatch):
    import csv

    from lfcam.cli import main
    from recon.bench import CSV_COLUMNS
    from recon.domain import model_domain

    pts = b.points(b.read_front(b.SHIPPED_FRONT), 1)
    rung = next(p for p in pts if p.label == "draft-n1 ×1")
    # faster than every other learned x1 and better than min-norm
    assert all(rung.seconds_per_lf < p.seconds_per_lf for p in pts if p.model and p.model != "draft-n1"
               and p.self_ensemble == 1 and not p.anytime)
    assert rung.psnr > next(p for p in pts if p.method == "min-norm").psnr
    for chosen in ("cf-hqs-n1", "cf-hqs-n1-noiseless"):
        fr = b.front(pts, b.domain_filter(chosen, 1, lambda m: model_domain(m).noiseless))
        assert any(p.model == "draft-n1" for p in fr)
        # on a machine twice as fast as the table's, a draft-n1 point is within 1 s: the most accurate such is the draft
        quick = [p for p in fr if p.method in b.LEARNED_METHODS and p.seconds_per_lf * 0.5 <= b.DRAFT_SECONDS]
        d = b.choose_quality(fr, "draft", factor=0.5)
        assert d.model == "draft-n1" and d.psnr == max(p.psnr for p in quick)
        # on one four times slower none is: the fastest front point within 3 dB of the best, as before the rung
        slow = b.choose_quality(fr, "draft", factor=4.0)
        best = b.choose_quality(fr, "best")
        assert slow.model != "draft-n1" and slow.psnr >= best.psnr - b.DRAFT_DB
        assert all(b.choose_quality(fr, q, factor=f) == b.choose_quality(fr, q) for q in ("standard", "best")
                   for f in (0.5, 4.0))
    # through the CLI: a 1-shot session, the shipped table's times halved as this machine's own front
    rows = [dict(r, seconds_per_lf=float(r["seconds_per_lf"]) * 0.5) for r in b.read_front(b.SHIPPED_FRONT)]
    front = tmp_path / "bench.csv"
    with open(front, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    monkeypatch.setenv("LFCAM_FRONT", str(tmp_path / "none.json"))
    s = tmp_path / "s"
    assert main(["simulate", "dead-leaves:0:32x40", "--shots", "1", "--out", str(s)]) == 0
    capsys.readouterr()
    assert main(["reconstruct", str(s), "--calibration", str(s / "truth" / "calibration.npz"), "--quality", "draft",
                 "--front", str(front), "--out", str(tmp_path / "r"), "--no-progress", "--format", "npz"]) == 0
    err = capsys.readouterr().err
    assert "--quality draft: draft-n1 " in err and "dB on validation (Begonia, N = 1)" in err
    assert (tmp_path / "r" / "lightfield.npz").is_file()
