"""The forward model gives the same numbers on CPU and GPU (runs where CUDA is present)."""
import pytest
import torch

from optics import cfa, modulation, noise
from optics.layout import psi_to_channels
from optics.sensing import SensingOperator

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")


@cuda
def test_sensing_operator_and_modulation_match_on_cpu_and_gpu():
    g = torch.Generator().manual_seed(0)
    geom = modulation.MaskGeometry(view_shift=(2.0, 2.0), offsets=[(0.0, 0.0), (1.5, 0.5)])
    mask = modulation.random_mask(geom.mask_shape((5, 5), (16, 20)), g)
    c = cfa.bayer((16, 20))
    psi_cpu = modulation.interpolated(mask, (5, 5), c, geom)
    psi_gpu = modulation.interpolated(mask.cuda(), (5, 5), c.cuda(), geom)
    assert torch.allclose(psi_cpu, psi_gpu.cpu(), atol=1e-5)
    p = psi_to_channels(psi_cpu)[None]
    V = torch.rand(1, 75, 16, 20, generator=g)
    I = torch.rand(1, 2, 16, 20, generator=g)
    a = SensingOperator(p).data_step(V, I, 0.05)
    b = SensingOperator(p.cuda()).data_step(V.cuda(), I.cuda(), 0.05)
    assert torch.allclose(a, b.cpu(), atol=1e-4)
    x = noise.approx(I.cuda(), noise.parse("low"))
    assert x.is_cuda and x.shape == I.shape


def test_operator_keeps_the_device_and_dtype_of_its_inputs():
    p = psi_to_channels(modulation.independent(1, (5, 5), cfa.bayer((4, 4))).double())[None]
    out = SensingOperator(p).data_step(torch.zeros(1, 75, 4, 4, dtype=torch.float64),
                                       torch.ones(1, 1, 4, 4, dtype=torch.float64), 0.1)
    assert out.dtype == torch.float64 and out.device == p.device
