"""recon.bench: configurations, measurement, Pareto front, csv and chart."""
import time

import numpy as np
import pytest
import torch

from lfio.lightfield import LightFieldError
from optics.layout import lf_to_channels, psi_to_channels
from optics.sensing import SensingOperator
from recon import bench
from recon.bench import Configuration, Result


def _res(label, method, psnr, sec, N=1, scene="s", iterations=None, model=None):
    cfg = Configuration(label, method, model, 1 if model else None, 0 if model else None, iterations, N)
    return Result(cfg, psnr, 0.5, sec, sec, scene, (5, 5, 8, 8))


# --- configurations ------------------------------------------------------------------------------

def test_configurations_cover_every_user_choice():
    for N in (1, 2, 3):
        cfgs = bench.configurations(N)
        labels = [c.label for c in cfgs]
        assert len(labels) == len(set(labels)), "labels must be unique"
        assert all(c.n_shots == N for c in cfgs)
        assert [c.method for c in cfgs].count("min-norm") == 1
        assert sorted(c.iterations for c in cfgs if c.method == "hqs-tv") == sorted(bench.HQS_TV_ITERATIONS)
        for model in bench.models_for("cf-hqs", N):
            full = {(c.self_ensemble, bool(c.consistency_steps)) for c in cfgs
                    if c.model == model and not c.anytime and not c.adaptive}
            assert full == {(se, cons) for se in bench.SELF_ENSEMBLES for cons in (False, True)}
            K = bench._model_json(model)["config"]["iterations"]
            ks = sorted(c.iterations for c in cfgs if c.model == model and c.anytime)
            assert ks == list(range(1, K))
            own = bench._model_json(model)["config"]
            stops = [c for c in cfgs if c.model == model and c.adaptive]
            if K > bench.ADAPTIVE_MIN_ITERATIONS:     # one point per threshold, one pass at the model's own steps
                assert [c.threshold for c in stops] == list(bench.ADAPTIVE_THRESHOLDS)
                assert {(c.self_ensemble, c.consistency_steps, c.iterations) for c in stops} == {
                    (1, int(own.get("consistency_steps", 0)), None)}
            else:                                      # a draft's few iterations leave nothing to stop early
                assert stops == []
        quick = bench.configurations(N, quick=True)
        assert {c.label for c in quick} <= set(labels) and len(quick) < len(cfgs)
        assert not any(c.anytime or c.adaptive for c in quick)


def test_models_serve_the_n_their_card_names():
    # cf-hqs-n2 was trained for N in {2, 3}: it serves both, and not N = 1
    assert "cf-hqs-n2" in bench.models_for("cf-hqs", 3)
    assert "cf-hqs-n2" not in bench.models_for("cf-hqs", 1)
    assert bench.models_for("ss-hqs", 1) == ["ss-hqs-n1"]
    assert bench.models_for("ss-hqs", 2) == []


def test_make_configured_method_applies_the_configuration():
    m = bench.make_configured_method(Configuration("x", "cf-hqs", "cf-hqs-n3", 2, 5, 4, 3))
    assert m.model.config.self_ensemble == 2 and m.model.config.consistency_steps == 5
    assert m.model.stop_after == 4
    full = bench.make_configured_method(Configuration("y", "cf-hqs", "cf-hqs-n3", 1, 0, None, 3))
    assert full.model.stop_after is None and m.margin < full.margin     # fewer iterations see less context
    tv = bench.make_configured_method(Configuration("hqs-tv 10 it", "hqs-tv", iterations=10, n_shots=1))
    assert tv.p.iterations == 10


# --- measurement -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def scene():
    _, lf = bench.load_scene("dead-leaves:3", (16, 20))
    shots, psi = bench.simulate_shots(lf, 2, seed=1)
    return lf, shots, psi


def test_simulated_shots_are_the_forward_model_at_training_scale(scene):
    lf, shots, psi = scene
    assert shots.shape == (2, 16, 20) and psi.shape == (2, 5, 5, 16, 20, 3)
    op = SensingOperator(psi_to_channels(torch.from_numpy(psi))[None])
    again = op.A(lf_to_channels(torch.from_numpy(lf))[None])[0].numpy()
    np.testing.assert_allclose(shots, again, rtol=1e-5, atol=1e-5)
    # the training distribution: per pixel and shot Σψ has mean U·V/2
    assert psi.mean(axis=(3, 4)).sum(axis=(1, 2, 3)).mean() == pytest.approx(12.5, rel=1e-4)


def test_simulated_shots_equal_what_lfcam_simulate_and_reconstruct_read(scene, tmp_path):
    from recon.pipeline import load_inputs
    from recon.simulate import simulate

    lf, shots, psi = scene
    simulate(lf, tmp_path / "s", 2, seed=1)
    inp = load_inputs(tmp_path / "s", tmp_path / "s" / "truth" / "calibration.npz")
    np.testing.assert_allclose(inp.shots, shots, rtol=1e-5, atol=1e-6)
    dense = inp.psi.dense(slice(None), slice(None)) if hasattr(inp.psi, "dense") else inp.psi
    np.testing.assert_allclose(dense, psi, rtol=1e-5, atol=1e-6)


def test_shots_through_learned_optics_equal_what_lfcam_simulate_optics_gives(scene, tmp_path):
    from optics.learned import LearnedOptics
    from recon.pipeline import load_inputs
    from recon.simulate import simulate

    lf = scene[0]
    optics = LearnedOptics("pinhole", seed=2)
    shots, psi = bench.simulate_shots(lf, 2, seed=4, optics=optics)
    simulate(lf, tmp_path / "s", 2, seed=4, optics=optics)
    inp = load_inputs(tmp_path / "s", tmp_path / "s" / "truth" / "calibration.npz")
    np.testing.assert_allclose(inp.shots, shots, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(inp.psi, psi, rtol=1e-5, atol=1e-6)
    assert (psi > 0).mean() > 0.99                           # not one-hot: the learned CFA passes every colour
    assert not np.allclose(psi, bench.simulate_shots(lf, 2, seed=4)[1])


class _Oracle:
    """Returns the truth plus a constant: a reconstruction of known PSNR."""
    margin = 0
    name = "oracle"

    def __init__(self, lf, offset=0.0, sleep=0.0):
        self.x = lf_to_channels(torch.from_numpy(lf))[None] + offset
        self.sleep = sleep

    def __call__(self, shots, psi):
        time.sleep(self.sleep)
        return self.x


def test_measure_scores_a_known_reconstruction(scene):
    lf, shots, psi = scene
    cfg = Configuration("oracle", "min-norm", n_shots=2)
    exact = bench.measure(cfg, shots, psi, lf, method=_Oracle(lf))
    assert exact.psnr == float("inf") and exact.epi_ssim == pytest.approx(1.0)
    off = bench.measure(cfg, shots, psi, lf, method=_Oracle(lf, 0.01))
    assert off.psnr == pytest.approx(40.0, abs=1e-4)        # MSE 1e-4
    assert off.epi_ssim < 1.0


def test_time_is_scaled_to_a_lytro_light_field(scene):
    lf, shots, psi = scene
    r = bench.measure(Configuration("sleep", "min-norm", n_shots=2), shots, psi, lf, method=_Oracle(lf, sleep=0.05))
    assert 0.05 <= r.seconds < 1.0
    assert r.seconds_per_lf == pytest.approx(r.seconds * 376 * 541 / (16 * 20))
    assert bench.scale_to_reference(1.0, (5, 5, 376, 541)) == pytest.approx(1.0)
    cpu = bench.measure(Configuration("sleep", "min-norm", n_shots=2), shots, psi, lf,
                        method=_Oracle(lf, sleep=0.05), clock="cpu")
    assert cpu.seconds < 0.04 and cpu.clock == "cpu"      # sleeping takes no CPU time


def test_measure_runs_real_methods(scene):
    lf, shots, psi = scene
    mn = bench.measure(Configuration("min-norm", "min-norm", n_shots=2), shots, psi, lf)
    learned = bench.measure(Configuration("n2", "cf-hqs", "cf-hqs-n2", 1, 0, None, 2), shots, psi, lf)
    assert learned.psnr > mn.psnr + 5 and np.isfinite(learned.seconds_per_lf)


# --- the front -----------------------------------------------------------------------------------

def _dominates(a, b):
    return (a.seconds_per_lf <= b.seconds_per_lf and a.psnr >= b.psnr
            and (a.seconds_per_lf < b.seconds_per_lf or a.psnr > b.psnr))


@pytest.mark.parametrize("seed", range(25))
def test_pareto_front_is_exactly_the_non_dominated_set(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    # coarse grids make ties in time and in PSNR common
    res = [_res(f"c{i}", "cf-hqs", float(rng.integers(0, 8)), float(rng.integers(1, 6)), model="m") for i in range(n)]
    # an iterate of a model trained without a loss on its iterates: not eligible
    assert not bench.anytime_valid("cf-hqs-n3-noiseless")
    res += [_res("any", "cf-hqs", 99.0, 0.1, iterations=3, model="cf-hqs-n3-noiseless")]
    front = bench.pareto_front(res)
    ids = {id(r) for r in front}
    assert all(r.config.iterations is None for r in front)
    eligible = res[:-1]
    for r in front:
        assert not any(_dominates(o, r) for o in eligible)
    for r in eligible:
        if id(r) not in ids:
            # dominated, or an exact tie of a front point
            assert any(_dominates(f, r) or (f.psnr == r.psnr and f.seconds_per_lf == r.seconds_per_lf) for f in front)
    assert [r.seconds_per_lf for r in front] == sorted(r.seconds_per_lf for r in front)
    assert [r.psnr for r in front] == sorted(r.psnr for r in front)


def test_adaptive_stopping_runs_until_the_update_settles_between_the_minimum_and_all_k(scene):
    lf, shots, psi = scene
    model = "cf-hqs-n3-noiseless"                          # K = 12, serves N = 2
    m = bench.make_configured_method(Configuration("a", "cf-hqs", model, 1, 0, None, 2, threshold=0.02))
    assert (m.threshold, m.min_iterations) == (0.02, bench.ADAPTIVE_MIN_ITERATIONS)

    def rec(**kw):
        return bench.reconstruct(bench.make_configured_method(Configuration("x", "cf-hqs", model, 1, 0, n_shots=2, **kw)),
                                 shots, psi)
    # a threshold nothing reaches: all K iterations; one every update is under: the minimum, V_4
    np.testing.assert_allclose(rec(threshold=0.0), rec(), atol=1e-6)
    np.testing.assert_allclose(rec(threshold=1e9), rec(iterations=bench.ADAPTIVE_MIN_ITERATIONS), atol=1e-6)
    assert np.abs(rec(threshold=1e9) - rec()).max() > 1e-3


def test_adaptive_points_stay_off_the_front_and_out_of_the_budget_table(tmp_path):
    from recon import budget

    full = _res("m ×1", "cf-hqs", 30.0, 10.0, model="m")
    stop = Result(Configuration("m ×1 adaptive<0.02", "cf-hqs", "m", 1, 0, None, 1, 0.02), 31.0, 0.5, 5.0, 5.0,
                  "s", (5, 5, 8, 8))
    assert [r.config.label for r in bench.pareto_front([full, stop])] == ["m ×1"]    # though it beats it in both
    bench.write_csv([full, stop], tmp_path / "b.csv", threads=1)
    rows = bench.read_csv(tmp_path / "b.csv")
    assert [r["threshold"] for r in rows] == ["", "0.02"] and [int(r["on_front"]) for r in rows] == [1, 0]
    assert [r.config for r in bench.results_from_rows(rows)] == [full.config, stop.config]
    assert [p.label for p in budget.points(rows, 1)] == ["m ×1"]


def test_anytime_points_join_the_front_only_when_trained_as_outputs(monkeypatch):
    res = [_res("full", "cf-hqs", 30.0, 10.0, model="m"), _res("k=3", "cf-hqs", 28.0, 3.0, iterations=3, model="m")]
    monkeypatch.setattr(bench, "anytime_valid", lambda model: False)
    assert [r.config.label for r in bench.pareto_front(res)] == ["full"]
    monkeypatch.setattr(bench, "anytime_valid", lambda model: True)
    assert [r.config.label for r in bench.pareto_front(res)] == ["k=3", "full"]


def test_claim_compares_with_hqs_tv_of_the_same_scene_and_n():
    res = [_res("tv10", "hqs-tv", 20.0, 50.0, iterations=10), _res("tv30", "hqs-tv", 22.0, 150.0, iterations=30),
           _res("fast", "cf-hqs", 25.0, 5.0, model="m"), _res("best", "cf-hqs", 26.0, 80.0, model="m"),
           _res("other scene", "cf-hqs", 10.0, 1.0, scene="t", model="m")]
    rows = {r["label"]: r for r in bench.claim(res)}
    assert set(rows) == {"fast", "best"}        # no hqs-tv on scene t: nothing to compare
    assert rows["fast"]["gain_db"] == pytest.approx(3.0) and rows["fast"]["speedup"] == pytest.approx(10.0)
    assert rows["fast"]["holds"] and not rows["best"]["holds"]      # best is slower than tv10
    assert rows["best"]["speedup_vs_best"] == pytest.approx(150.0 / 80.0)   # … but faster than tv30


# --- files ---------------------------------------------------------------------------------------

def test_csv_has_a_header_comment_and_the_columns_and_round_trips(tmp_path):
    res = [_res("a", "min-norm", 5.0, 0.5), _res("b", "cf-hqs", 30.0, 8.0, N=2, model="m"),
           _res("b k=1", "cf-hqs", 7.0, 1.0, N=2, iterations=1, model="cf-hqs-n2")]
    bench.write_csv(res, tmp_path / "b.csv", threads=1)
    first = (tmp_path / "b.csv").read_text().splitlines()[0]
    assert first.startswith("# ") and "threads=1" in first and bench.machine().split(",")[0] in first
    rows = bench.read_csv(tmp_path / "b.csv")
    assert tuple(rows[0]) == bench.CSV_COLUMNS
    assert [int(r["on_front"]) for r in rows] == [1, 1, 0] and [int(r["anytime"]) for r in rows] == [0, 0, 1]
    back = bench.results_from_rows(rows)
    assert [r.config for r in back] == [r.config for r in res]
    assert [r.psnr for r in back] == [5.0, 30.0, 7.0]


def test_chart_is_written(tmp_path):
    res = [_res("min-norm", "min-norm", 5.0, 0.5), _res("hqs-tv 10 it", "hqs-tv", 20.0, 50.0, iterations=10),
           _res("m ×1", "cf-hqs", 30.0, 8.0, model="m"), _res("m k=1", "cf-hqs", 7.0, 1.0, iterations=1, model="cf-hqs-n1"),
           _res("m ×1", "cf-hqs", 31.0, 8.0, N=3, scene="t", model="m")]
    bench.plot_speed_accuracy(res, tmp_path / "c.png")
    import cv2
    img = cv2.imread(str(tmp_path / "c.png"))
    assert img is not None and img.shape[0] > 300 and img.shape[1] > 600


def _shipped_front():
    from recon.budget import SHIPPED_FRONT

    return bench.results_from_rows(bench.read_csv(SHIPPED_FRONT))


def test_the_ladder_is_each_rung_models_row_at_its_shipped_settings():
    import json

    from recon.models import WEIGHTS_DIR

    for (scene, N), g in bench.groups(_shipped_front()).items():
        rungs = bench.ladder(g)
        names = bench.ladder_models(N)
        # every rung's model is shipped (draft-n1, draft-n2, draft-n3 included) and on it, in ladder order
        assert all((WEIGHTS_DIR / f"{names[k]}.json").is_file() for k in bench.LADDER)
        assert [rung for rung, _ in rungs] == list(bench.LADDER)
        for rung, r in rungs:
            cfg = json.loads((WEIGHTS_DIR / f"{names[rung]}.json").read_text())["config"]
            same = [x for x in g if x.config.model == names[rung] and x.config.iterations is None and not x.config.adaptive
                    and x.config.self_ensemble == cfg["self_ensemble"]
                    and x.config.consistency_steps == cfg["consistency_steps"]]
            assert same == [r]
        # draft to best: slower and more accurate at each step on the validation scene
        if scene == "Begonia":
            assert [r.config.label for _, r in rungs][-1] == f"cf-hqs-n{N}-noiseless ×8 +cons"
            assert all(a.seconds_per_lf < b.seconds_per_lf and a.psnr < b.psnr
                       for (_, a), (_, b) in zip(rungs, rungs[1:]))


def test_anytime_curves_run_from_k1_into_the_models_own_output():
    g = [_res("m ×1", "cf-hqs", 30.0, 8.0, model="m"), _res("m ×1 +cons", "cf-hqs", 30.2, 9.0, model="m"),
         _res("m k=2", "cf-hqs", 20.0, 2.0, iterations=2, model="m"), _res("m k=1", "cf-hqs", 7.0, 1.0, iterations=1,
                                                                            model="m"),
         _res("o k=1", "cf-hqs", 9.0, 1.0, iterations=1, model="o"), _res("min-norm", "min-norm", 5.0, 0.1)]
    curves = bench.anytime_curves(g)
    assert [r.config.label for r in curves["m"]] == ["m k=1", "m k=2", "m ×1"]
    assert [r.config.label for r in curves["o"]] == ["o k=1"]          # no full output measured: the iterates only
    assert bench.ladder(g) == []                                          # no shipped model of a rung


def test_the_chart_draws_the_ladder_and_the_anytime_curves_from_the_bench_rows(tmp_path):
    g = [r for r in _shipped_front() if r.scene == "Begonia" and r.config.n_shots == 3]
    drawn = bench.plot_speed_accuracy(g, tmp_path / "c.png")[("Begonia", 3)]
    want = {"draft": "draft-n3 ×1", "standard": "cf-hqs-n3 ×2", "best": "cf-hqs-n3-noiseless ×8 +cons"}
    assert {rung: r.config.label for rung, r in drawn["ladder"]} == want
    # the plotted ladder line goes through those rows' (time, PSNR), draft first
    xs, ys = drawn["lines"]["ladder"]
    rows = {r.config.label: r for r in g}
    assert xs == [rows[want[k]].seconds_per_lf for k in bench.LADDER]
    assert ys == pytest.approx([rows[want[k]].psnr for k in bench.LADDER])
    # one anytime curve per model with iterates in the table, through every k, into its x1 row
    models = {r.config.model for r in g if r.config.anytime}
    stopped = {r.config.model for r in g if r.config.adaptive}
    assert set(drawn["lines"]) == {"ladder", *(f"anytime:{m}" for m in models), *(f"adaptive:{m}" for m in stopped)}
    # the adaptive points of each model, loosest threshold first, dotted into its one-pass row at the same steps
    for m in stopped:
        xs, ys = drawn["lines"][f"adaptive:{m}"]
        stops = sorted((r for r in g if r.config.model == m and r.config.adaptive), key=lambda r: -r.config.threshold)
        one = next(r for r in g if r.config.model == m and r.config.label == stops[0].config.label.split(" adaptive")[0])
        assert xs == [r.seconds_per_lf for r in stops] + [one.seconds_per_lf]
        assert not any(id(r) in {id(f) for f in drawn["front"]} for r in stops)
    for m in models:
        xs, ys = drawn["lines"][f"anytime:{m}"]
        chain = sorted((r for r in g if r.config.model == m and r.config.anytime), key=lambda r: r.config.iterations)
        assert xs == [r.seconds_per_lf for r in chain] + [rows[f"{m} ×1"].seconds_per_lf]
    assert (tmp_path / "c.png").stat().st_size < 300_000


def test_load_scene_specs_and_sizes():
    name, lf = bench.load_scene("sample", (32, 40))
    assert name == "Begonia sample" and lf.shape == (5, 5, 32, 40, 3) and lf.dtype == np.float32
    name, lf = bench.load_scene("dead-leaves:4", (24, 28))
    assert name == "dead leaves 4" and lf.shape == (5, 5, 24, 28, 3)
    with pytest.raises(LightFieldError, match="smaller"):
        bench.load_scene("sample", (256, 40))
    with pytest.raises(ValueError):
        bench.parse_size("12by3")
