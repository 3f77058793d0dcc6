"""A shipped model trained with learned optics in the speed–accuracy bench and the stability sweeps:
measured on shots through its own CFA and mask distribution, marked learned, drawn apart."""
import numpy as np
import pytest
import torch

import recon.models
import recon.names
from optics.learned import LearnedOptics
from recon import bench, budget, stability
from recon.models import load_optics, save_model
from recon.perturb import ShotsConfig, perturb, scene_margin
from recon.unrolled import ModelConfig, UnrolledHQS
from scenes import dead_leaves

NAME = "tiny-learned-n1"


@pytest.fixture
def shipped_learned(tmp_path, monkeypatch):
    """The package's shipped models replaced by one tiny model with learned optics for N = 1 whose
    CFA tile has a dark filter at (0, 0) (0 in every colour), where Bayer RGGB has red."""
    torch.manual_seed(0)
    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    model.optics = LearnedOptics("interpolated", seed=3)
    model.optics.mask.fit_uniform_(5, seed=3)
    with torch.no_grad():
        model.optics.cfa.tile[0, 0] = 0.0
    save_model(tmp_path / NAME, model, {"n_shots": [1], "optics": model.optics.to_json(), "noise": "g=0.33"})
    monkeypatch.setattr(recon.names, "WEIGHTS_DIR", tmp_path)
    monkeypatch.setattr(recon.models, "WEIGHTS_DIR", tmp_path)
    return NAME


def _dark_at_tile_origin(psi) -> bool:
    """Whether ψ ``[N, U, V, H, W, 3]`` is 0 on every pixel of the 4-periodic sub-lattice (0, 0)."""
    return bool((np.asarray(psi)[:, :, :, 0::4, 0::4, :] == 0).all())


def test_a_learned_optics_model_is_configured_as_another_camera(shipped_learned):
    cfgs = bench.configurations(1)
    mine = [c for c in cfgs if c.model == NAME]
    assert [(c.label, c.optics, c.self_ensemble, c.consistency_steps) for c in mine] == [
        (f"{NAME} ×1", "learned", 1, 0)]                      # its own setting, no anytime or adaptive points
    assert all(c.optics == "fixed" for c in cfgs if c.model != NAME)
    assert mine[0].learned_optics and bench.has_learned_optics(NAME)
    assert [c for c in stability.stability_configurations(1, quick=True) if c.model == NAME] == mine


def test_its_bench_row_is_measured_through_its_own_optics_marked_and_drawn_as_a_star(shipped_learned, tmp_path):
    scene, lf = bench.load_scene("dead-leaves:1", (16, 24))
    shots_for = bench.SceneShots(lf, 1, seed=0)
    cfg = next(c for c in bench.configurations(1) if c.model == NAME)
    shots, psi = shots_for(cfg)
    want_shots, want_psi = bench.simulate_shots(lf, 1, seed=0, optics=load_optics(NAME))
    assert np.array_equal(shots, want_shots) and np.array_equal(psi, want_psi)
    assert _dark_at_tile_origin(psi) and not _dark_at_tile_origin(shots_for.base[1])   # Bayer: red there
    assert shots_for(bench.Configuration("min-norm", "min-norm", n_shots=1)) is shots_for.base

    results = bench.run_bench([(scene, lf)], [1], quick=True)
    learned = [r for r in results if r.config.model == NAME]
    assert len(learned) == 1
    own = bench.measure(cfg, want_shots, want_psi, lf, scene=scene)
    on_bayer = bench.measure(cfg, *shots_for.base, lf, scene=scene)
    assert learned[0].psnr == pytest.approx(own.psnr, abs=1e-9) and abs(own.psnr - on_bayer.psnr) > 0.01

    # the table: marked learned, never on the front; read back the same; budget never picks it
    rows = bench.rows(results)
    row = next(r for r in rows if r["model"] == NAME)
    assert row["optics"] == "learned" and row["on_front"] == 0
    assert {r["optics"] for r in rows if r["model"] != NAME} == {"fixed"}
    back = bench.results_from_rows([{k: str(v) for k, v in r.items()} for r in rows])
    assert [r.config.learned_optics for r in back] == [r.config.learned_optics for r in results]
    assert NAME not in {p.model for p in budget.points([{k: str(v) for k, v in r.items()} for r in rows], 1)}

    # the chart: its point drawn apart, labelled, off the front
    drawn = bench.plot_speed_accuracy(results, tmp_path / "chart.png")
    panel = drawn[(scene, 1)]
    assert panel["learned_optics"] == learned and learned[0] not in panel["front"]
    assert bench._short(learned[0]).endswith("· learned optics")
    assert (tmp_path / "chart.png").stat().st_size > 10_000


def _scene(size=(12, 16)):
    m = scene_margin()
    return stability._as_scene(("dl", dead_leaves((size[0] + 2 * m, size[1] + 2 * m), (5, 5), seed=2)), size)


def test_every_perturbation_of_the_learned_shots_goes_through_its_cfa(shipped_learned):
    cfg = next(c for c in bench.configurations(1) if c.model == NAME)
    sc = stability.shots_config(cfg, 1, seed=0)
    assert sc.optics is not None and sc.ccm == "interpolated"
    scene = _scene()
    for sweep, levels in stability.QUICK_SWEEPS.items():
        for level in levels:
            trial = perturb(sweep, scene, level, sc)
            assert _dark_at_tile_origin(trial.psi_true), (sweep, level)
            assert not _dark_at_tile_origin(perturb(sweep, scene, level, ShotsConfig(n_shots=1)).psi_true)
    # the ψ-model sweep sees the same optics through each CCM model
    a = perturb("psi_model", scene, "independent", sc).psi_true
    b = perturb("psi_model", scene, "interpolated", sc).psi_true
    assert not torch.equal(a, b) and _dark_at_tile_origin(a)


def test_its_stability_rows_are_through_its_own_optics_and_marked_learned(shipped_learned, tmp_path):
    cfg = next(c for c in bench.configurations(1) if c.model == NAME)
    tv = bench.Configuration("hqs-tv 10 it", "hqs-tv", iterations=10, n_shots=1)
    scene = _scene()
    sweeps = {"noise": ["none", "g=0.1"]}
    rows = stability.run_stability([("dl", scene.lf)], [1], tmp_path, [tv, cfg], size=scene.shape, sweeps=sweeps,
                                   progress=False)
    mine = [r for r in rows if r["model"] == NAME]
    assert len(mine) == 2 and {r["optics"] for r in mine} == {"learned"}
    assert {r["optics"] for r in rows if r["model"] != NAME} == {"fixed"}
    # the row is the model on its own optics' trial, not on the fixed optics' one
    method = bench.make_configured_method(cfg)
    for level, r in zip(sweeps["noise"], mine):
        own = stability.score(cfg, method, perturb("noise", scene, level, stability.shots_config(cfg, 1)), 1,
                              "dl", 1, "noise", level)
        fixed = stability.score(cfg, method, perturb("noise", scene, level, ShotsConfig(n_shots=1)), 1,
                                "dl", 1, "noise", level)
        assert float(r["psnr"]) == pytest.approx(own.psnr, abs=1e-3) and abs(own.psnr - fixed.psnr) > 0.01
    back = stability.points_from_rows(stability.read_csv(tmp_path / "stability.csv"))
    assert {p.config.learned_optics for p in back if p.config.model == NAME} == {True}
    assert (tmp_path / "stability_noise_n1.png").is_file()
