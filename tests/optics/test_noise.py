import pytest
import torch

from optics import noise


@pytest.mark.parametrize("preset", ["low", "high"])
@pytest.mark.parametrize("level", [0.05, 0.3])
def test_exact_noise_mean_and_variance_match_eq36(preset, level):
    sensor = noise.parse(preset)
    g = torch.Generator().manual_seed(0)
    n = 200_000
    I = torch.full((n,), level, dtype=torch.float64)
    x = noise.exact(I, sensor, g)
    var_theory = float(noise.variance(torch.tensor(level), sensor))
    # sampling errors: mean ~ sqrt(var/n); sample variance ~ var·sqrt(2/n)
    assert abs(float(x.mean()) - level) < 5 * (var_theory / n) ** 0.5
    assert abs(float(x.var()) / var_theory - 1) < 5 * (2 / n) ** 0.5


def test_exact_noise_is_quantised_and_clipped():
    sensor = noise.SensorNoise(gain=1.0)
    x = noise.exact(torch.tensor([0.0, 0.5, 2.0]).repeat(1000), sensor, torch.Generator().manual_seed(1))
    step = 1 / (sensor.gain * sensor.levels)
    assert torch.allclose(x / step, torch.round(x / step), atol=1e-3)
    assert float(x.max()) <= 1 / sensor.gain + 1e-9    # full well
    assert float(x.min()) >= 0


def test_approx_noise_moments_and_gradient():
    sensor = noise.parse("high")
    g = torch.Generator().manual_seed(2)
    I = torch.full((200_000,), 0.2, requires_grad=True)
    x = noise.approx(I, sensor, g)
    var_theory = float(noise.variance(torch.tensor(0.2), sensor))
    xd = x.detach()
    assert abs(float(xd.mean()) - 0.2) < 5 * (var_theory / 2e5) ** 0.5
    assert abs(float(xd.var()) / var_theory - 1) < 0.02
    x.sum().backward()
    assert torch.isfinite(I.grad).all() and float(I.grad.mean()) == pytest.approx(1.0, abs=0.05)


def test_parse_specs():
    assert noise.parse("none") is None
    assert noise.parse("low").gain == 1.0 and noise.parse("high").gain == 0.33
    assert noise.parse("g=0.5").gain == 0.5
    for bad in ("g=abc", "g=-1", "loud"):
        with pytest.raises(ValueError):
            noise.parse(bad)
