"""recon.engine: the channels-last engine matches eager; the allocator setting is safe to repeat."""
from __future__ import annotations

import platform
import sys

import pytest
import torch

from optics import cfa, modulation
from optics.sensing import SensingOperator
from recon import engine
from recon.methods import LearnedMethod
from recon.unrolled import ModelConfig, UnrolledHQS


def _problem(n_shots=2, h=18, w=22):
    g = torch.Generator().manual_seed(3)
    psi = modulation.independent(n_shots, (3, 3), cfa.bayer((h, w)), g)      # [N, U, V, H, W, 3]
    from optics.layout import psi_to_channels
    p = psi_to_channels(psi)[None]
    L = torch.rand(1, 27, h, w, generator=g)
    I = SensingOperator(p).A(L)
    return I, p


def _model(prior="conv2d", data_step="closed-form"):
    torch.manual_seed(0)
    return UnrolledHQS(ModelConfig(data_step=data_step, iterations=2, prior=prior, features=8, layers=3,
                                   views=(3, 3))).eval()


@pytest.mark.parametrize("data_step", ["closed-form", "gradient"])
def test_channels_last_matches_eager(data_step):
    I, psi = _problem()
    model = _model(data_step=data_step)
    with torch.no_grad():
        ref = model(I, psi, clip=False)
        before = {k: v.clone() for k, v in model.state_dict().items()}
        engine.prepare(model, "channels-last")
        w = model.prox[0].residual.convs[0].weight
        assert w.is_contiguous(memory_format=torch.channels_last) and not w.is_contiguous()
        out = model(I, psi, clip=False)
        V = model.iterate(SensingOperator(psi), I)
    assert V.is_contiguous()                      # the data steps read NCHW
    assert (out - ref).abs().max().item() < 1e-4
    for k, v in model.state_dict().items():       # values, names and shapes kept
        assert torch.equal(v, before[k])
    engine.prepare(model, "eager")
    assert model.prox[0].residual.convs[0].weight.is_contiguous()


def test_learned_method_uses_the_default_engine_and_other_priors_keep_nchw():
    m = LearnedMethod(_model(), "t")
    assert m.engine == engine.DEFAULT_ENGINE == "auto"        # channels-last on the CPU
    assert m.model.prox[1].residual.convs[-1].weight.is_contiguous(memory_format=torch.channels_last)
    ms = LearnedMethod(_model(prior="multiscale"), "t")
    assert all(p.is_contiguous() for p in ms.model.parameters())
    off_cpu = engine.prepare(_model().to("meta"), "auto")     # any other device: eager, untouched
    assert all(p.is_contiguous() for p in off_cpu.parameters())
    with pytest.raises(ValueError, match="unknown engine"):
        engine.prepare(_model(), "onnx")


def test_tune_allocator_is_idempotent():
    first = engine.tune_allocator()
    assert engine.tune_allocator() is first
    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert first is True
    x = torch.ones(16, 1024, 1024)               # 64 MB, over glibc's default mmap threshold
    assert x.sum().item() == 16 * 1024 * 1024
