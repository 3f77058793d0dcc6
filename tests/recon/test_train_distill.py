"""recon.train: distillation (optim.teacher, optim.distill), the loss target a teacher's reconstruction."""
import json

import numpy as np
import pytest
import torch

from lfcam.cli import main
from recon.data import PatchSampler
from recon.models import save_model
from recon.train import ConfigError, anytime_loss, load_config, read_lineage, target_l1, teach, train_step
from recon.unrolled import ModelConfig, UnrolledHQS


def _teacher(path, self_ensemble=1, n_shots=(1, 2), seed=0):
    """A tiny model saved at ``path`` as a teacher (K = 2, F = 8, like the tiny run's student)."""
    torch.manual_seed(seed)
    t = UnrolledHQS(ModelConfig(iterations=2, features=8, layers=4, self_ensemble=self_ensemble))
    save_model(path, t, {"n_shots": list(n_shots), "val_psnr": 12.5})
    return path.with_suffix(".safetensors")


def _step(cfg, model, teacher):
    opt = torch.optim.Adam(model.parameters(), lr=0.0)   # the loss is what is compared; no update
    return train_step(model, model, opt, PatchSampler(cfg.data, seed=0), torch.Generator().manual_seed(1),
                      cfg, 1, "cpu", teacher).item()


def test_the_loss_target_is_the_teachers_reconstruction(tmp_path, tiny_run_config):
    from recon.models import load_model
    path = _teacher(tmp_path / "t")
    cfg = load_config(tiny_run_config(tmp_path / "a.toml", str(tmp_path / "a")), [f"optim.teacher='{path}'"])
    teacher = load_model(path)
    student = load_model(path).train()          # the teacher's own weights: nothing left to learn from it
    assert _step(cfg, student, teacher) < 1e-5
    truth_loss = _step(cfg, student, None)
    assert truth_loss > 1e-2                    # against the ground truth the same model is far off
    # distill mixes the two targets in proportion
    cfg.optim.distill = 0.25
    assert _step(cfg, student, teacher) == pytest.approx(0.75 * truth_loss, rel=1e-4)
    # anytime: every iterate against the teacher's finished output, which only V_K reproduces
    cfg.optim.distill, cfg.optim.anytime = 1.0, True
    assert _step(cfg, student, teacher) > 1e-3
    cfg.optim.anytime_weights = [0.0, 1.0]
    assert _step(cfg, student, teacher) < 1e-5


def test_teach_runs_the_teachers_ensemble_without_gradients(tmp_path):
    from optics.layout import lf_to_channels, psi_to_channels
    from recon.bench import simulate_shots
    from recon.models import load_model

    teacher = load_model(_teacher(tmp_path / "t", self_ensemble=8))
    lf = np.random.default_rng(0).random((5, 5, 16, 16, 3), dtype=np.float32)
    shots, psi = simulate_shots(lf, 1)
    I, p = torch.from_numpy(shots)[None], psi_to_channels(torch.from_numpy(psi))[None].requires_grad_(True)
    out = teach(teacher, I, p)
    assert not out.requires_grad
    with torch.no_grad():
        assert torch.equal(out, teacher(I, p))
        teacher.config.self_ensemble = 1        # the ensemble is part of what it teaches
        assert not torch.allclose(out, teacher(I, p))
    truth = lf_to_channels(torch.from_numpy(lf))[None]
    assert target_l1(out, truth).item() == pytest.approx(torch.nn.functional.l1_loss(out, truth).item())
    assert anytime_loss(UnrolledHQS(ModelConfig(iterations=2, features=8, layers=2)), I, p.detach(), truth,
                        [0.0, 1.0], out, 1.0).item() > 0


def test_a_distilled_run_records_its_teacher_and_refuses_a_bad_one(tmp_path, tiny_run_config, capsys):
    path = _teacher(tmp_path / "t", self_ensemble=2)
    cfg = tiny_run_config(tmp_path / "a.toml", str(tmp_path / "a"), steps=2)
    teach_it = ["--set", f"optim.teacher='{path}'", "--set", "optim.distill=0.5", "--no-progress"]
    assert main(["train", str(cfg), *teach_it]) == 0
    card = json.loads((tmp_path / "a" / "model.json").read_text())["card"]
    assert card["teacher"] == {"model": str(path), "distill": 0.5, "iterations": 2, "features": 8, "layers": 4,
                               "self_ensemble": 2, "consistency_steps": 0, "val_psnr": 12.5}
    assert json.loads((tmp_path / "a" / "config.json").read_text())["optim"]["teacher"] == str(path)
    # a warm start with a teacher has it in its lineage too
    cfg_w = tiny_run_config(tmp_path / "w.toml", str(tmp_path / "w"), steps=1)
    assert main(["train", str(cfg_w), "--init", str(tmp_path / "a" / "model.safetensors"), *teach_it]) == 0
    assert read_lineage(tmp_path / "w")["teacher"] == str(path)
    # refused before training: a missing teacher, one not trained for the run's N, a weight alone
    capsys.readouterr()
    assert main(["train", str(tiny_run_config(tmp_path / "b.toml", str(tmp_path / "b"))),
                 "--set", f"optim.teacher='{tmp_path / 'none.safetensors'}'", "--no-progress"]) == 2
    assert "optim.teacher" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()        # refused before anything was written
    n3 = _teacher(tmp_path / "t3", n_shots=(3,))
    assert main(["train", str(tiny_run_config(tmp_path / "c.toml", str(tmp_path / "c"))),
                 "--set", f"optim.teacher='{n3}'", "--no-progress"]) == 2
    assert "trained for N in [3]" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="optim.teacher is not"):
        load_config(cfg, ["optim.distill=0.5"])
    with pytest.raises(ConfigError, match=r"optim.distill must be in \[0, 1\]"):
        load_config(cfg, [f"optim.teacher='{path}'", "optim.distill=1.5"])
