"""recon.pipeline: progress of an unrolled network by prior step; the labelled preview."""
import numpy as np
import pytest
import torch

from lfcam.cli import main
from recon import pipeline
from recon.methods import LearnedMethod
from recon.unrolled import ModelConfig, UnrolledHQS


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipe") / "s"
    assert main(["simulate", "dead-leaves:5:20x24", "--shots", "1", "--out", str(d)]) == 0
    return pipeline.load_inputs(d, d / "truth" / "calibration.npz")


@pytest.mark.parametrize("tile,ensemble", [(0, 2), (12, 1)])
def test_progress_counts_prior_steps_over_all_tiles(inputs, tile, ensemble):
    torch.manual_seed(0)
    model = UnrolledHQS(ModelConfig(iterations=3, features=8, self_ensemble=ensemble))
    seen = []
    lf = pipeline.run(LearnedMethod(model, "tiny"), inputs, tile=tile, progress=lambda d, t: seen.append((d, t)))
    tiles = 1 if tile == 0 else 2 * 2                     # 20x24 in cores of 12
    total = tiles * 3 * ensemble
    assert seen[0] == (0, total) and seen[-1] == (total, total)
    assert len(seen) > tiles + 1                          # it moved within tiles, not only after each
    assert all(t == total for _, t in seen) and [d for d, _ in seen] == sorted(d for d, _ in seen)
    assert all(not p._forward_hooks for p in model.prox)  # hooks removed
    assert lf.shape == (5, 5, 20, 24, 3)


def test_labelled_preview_is_larger_than_the_plain_one_and_says_the_psnr():
    lf = np.random.default_rng(0).random((5, 5, 30, 40, 3), dtype=np.float32)
    plain = pipeline.preview(lf)
    img = pipeline.labelled_preview(lf, psnr=31.25, title="t")
    assert img.shape[1] >= 480 > plain.shape[1] and img.dtype == np.uint8
    no_psnr = pipeline.labelled_preview(lf, title="t")
    # the PSNR text is drawn in the footer, right of the scale bar
    assert (img[-30:] != no_psnr[-30:]).any() and (img[:-30] == no_psnr[:-30]).all()


def test_a_learned_optics_model_sees_psi_at_the_scale_it_was_trained_at(tmp_path):
    """load_inputs brings every calibration to the U(0, 1) × Bayer scale; a network trained with
    learned optics saw ψ at its optics' own scale (recon.data.simulate_learned_batch), which its
    LearnedMethod restores: here a bright tile that passes ~2.7x the light of Bayer's."""
    from optics.learned import LearnedOptics
    from recon.data import simulate_learned_batch
    from recon.simulate import simulate
    from scenes.source import load

    optics = LearnedOptics("interpolated", seed=2)
    with torch.no_grad():
        optics.cfa.tile.mul_(0.2).add_(0.8)
    lf, _ = load("dead-leaves:3:24x24", (5, 5))
    simulate(lf, tmp_path / "s", 2, optics=optics, seed=1)
    inputs = pipeline.load_inputs(tmp_path / "s", tmp_path / "s" / "truth" / "calibration.npz")
    reference = inputs.psi.mean(axis=(3, 4)).sum(axis=(1, 2, 3))            # per shot: U·V/2
    assert np.allclose(reference, 25 / 2, rtol=1e-4)

    torch.manual_seed(0)
    model = UnrolledHQS(ModelConfig(iterations=1, features=8))
    model.optics = optics
    seen = []
    model.register_forward_pre_hook(lambda m, args: seen.append(args[1].sum(dim=2).mean().item()))
    method = LearnedMethod(model, "learned")
    pipeline.run(method, inputs)
    trained = simulate_learned_batch(torch.from_numpy(lf)[None], 2, optics, "none", torch.Generator().manual_seed(4))
    trained_sum = float(trained["psi"].detach().sum(dim=2).mean())
    assert trained_sum / (25 / 2) > 2.3                      # the scale matters here
    assert seen and abs(seen[0] / trained_sum - 1) < 0.05, (seen, trained_sum)
    assert method.psi_scale == pytest.approx(optics.psi_sum((5, 5)) / 12.5)

    # a fixed-optics network keeps the reference scale
    plain = UnrolledHQS(ModelConfig(iterations=1, features=8))
    seen.clear()
    plain.register_forward_pre_hook(lambda m, args: seen.append(args[1].sum(dim=2).mean().item()))
    pipeline.run(LearnedMethod(plain, "plain"), inputs)
    assert seen[0] == pytest.approx(12.5, rel=1e-3)
