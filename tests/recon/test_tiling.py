import numpy as np
import torch

from lfio.calibration import CompactPsi
from optics import cfa, modulation
from optics.layout import channels_to_lf, psi_to_channels
from recon.baselines import MinNorm
from recon.methods import LearnedMethod
from recon.tiling import reconstruct_tiled
from recon.unrolled import ModelConfig, UnrolledHQS


def test_tiled_equals_untiled():
    torch.manual_seed(0)
    H, W = 37, 45
    g = torch.Generator().manual_seed(1)
    psi = modulation.independent(2, (5, 5), cfa.bayer((H, W)), g)
    shots = torch.rand(2, H, W, generator=g) * 5
    model = UnrolledHQS(ModelConfig(iterations=2, features=8, prior="multiscale"))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
        model.mu.fill_(0.3)
    method = LearnedMethod(model.eval(), "test")
    whole = channels_to_lf(method(shots[None], psi_to_channels(psi)[None])[0], (5, 5)).numpy()
    calls = []
    tiled = reconstruct_tiled(method, shots, psi, margin=method.margin, tile=16,
                              progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (9, 9)                       # 3 x 3 tiles
    assert np.abs(tiled - whole).max() < 1e-5
    # with too small a margin the tiles would differ: the margin matters
    bad = reconstruct_tiled(method, shots, psi, margin=2, tile=16)
    assert np.abs(bad - whole).max() > 1e-3


def test_tiling_from_a_compact_psi_equals_the_dense_psi():
    g = torch.Generator().manual_seed(3)
    psi = modulation.independent(2, (5, 5), cfa.bayer((30, 26)), g)
    shots = torch.rand(2, 30, 26, generator=g)
    compact = CompactPsi.from_dense(psi.numpy())
    method = MinNorm()
    a = reconstruct_tiled(method, shots, psi, margin=2, tile=10)
    b = reconstruct_tiled(method, shots, compact, margin=2, tile=10)
    assert np.array_equal(a, b)
