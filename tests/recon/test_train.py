import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from lfcam.cli import main
from recon.train import ConfigError, load_config


@pytest.fixture
def tiny_cfg(tiny_run_config):
    """``tiny_cfg(tmp_path, out, steps=4)``: a tiny config training into tmp_path/out."""
    return lambda tmp_path, out, steps=4: tiny_run_config(tmp_path / f"{out}.toml", str(tmp_path / out), steps)


def _weights(path):
    return load_file(str(path))


def test_resume_continues_exactly(tmp_path, tiny_cfg):
    assert main(["train", str(tiny_cfg(tmp_path, "a")), "--no-progress"]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "b")), "--steps", "2", "--no-progress"]) == 0
    with (tmp_path / "b" / "log.csv").open("a") as f:   # a row logged after the last checkpoint
        f.write("3,0.1,0.5,0.001,\n")
    assert main(["train", str(tiny_cfg(tmp_path, "b")), "--resume", "--no-progress"]) == 0
    wa = _weights(tmp_path / "a" / "model.safetensors")
    wb = _weights(tmp_path / "b" / "model.safetensors")
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    log = (tmp_path / "b" / "log.csv").read_text().splitlines()
    assert log[0] == "step,hours,loss,lr,val_psnr"
    rows = [r.split(",") for r in log[1:]]
    assert [int(r[0]) for r in rows] == sorted(int(r[0]) for r in rows)   # resumed log stays in order
    assert [r[0] for r in rows if r[4]] == ["2", "4"]       # validation every 2 steps, across the resume
    assert float(rows[-1][3]) == pytest.approx(1e-4)          # lr decayed at step 3
    assert (tmp_path / "b" / "curves.png").stat().st_size > 1000


def test_weight_average_follows_its_recursion():
    from recon.train import WeightAverage
    net = torch.nn.Linear(3, 2)
    avg = WeightAverage(net, 0.75)
    w0 = net.weight.detach().clone()
    with torch.no_grad():
        net.weight.add_(4.0)
    avg.update(net)
    assert torch.allclose(avg.model.weight, w0 + 1.0)          # 0.75·w0 + 0.25·(w0 + 4)
    assert not avg.model.weight.requires_grad and net.weight.requires_grad


def test_an_averaging_run_validates_and_ships_the_average_and_resumes_exactly(tmp_path, tiny_cfg):
    import json
    ema = ["--set", "optim.ema=0.5", "--no-progress"]
    assert main(["train", str(tiny_cfg(tmp_path, "a")), *ema]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "b")), "--steps", "2", *ema]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "b")), "--resume", *ema]) == 0
    ck = _weights(tmp_path / "a" / "checkpoint.safetensors")
    shipped = _weights(tmp_path / "a" / "model.safetensors")
    # the model file holds the averaged weights, which are not the raw ones
    assert all(torch.equal(shipped[k], ck[f"average.{k}"]) for k in shipped)
    assert any(not torch.equal(shipped[k], ck[f"model.{k}"]) for k in shipped)
    wb = _weights(tmp_path / "b" / "model.safetensors")
    assert all(torch.equal(shipped[k], wb[k]) for k in shipped)        # the average survived the resume
    assert json.loads((tmp_path / "a" / "model.json").read_text())["card"]["ema"] == 0.5
    # a run that did not average can start averaging: the average starts at its weights
    assert main(["train", str(tiny_cfg(tmp_path, "c")), "--steps", "2", "--no-progress"]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "c")), "--steps", "3", "--resume", *ema]) == 0
    assert "average.mu" in _weights(tmp_path / "c" / "checkpoint.safetensors")


def test_resume_with_another_config_keeps_the_earlier_one_on_record(tmp_path, tiny_cfg):
    import json
    assert main(["train", str(tiny_cfg(tmp_path, "r")), "--steps", "2", "--no-progress"]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "r")), "--steps", "2", "--resume", "--no-progress"]) == 0
    assert not list((tmp_path / "r").glob("config.until-*.json"))   # same config: nothing to keep
    assert main(["train", str(tiny_cfg(tmp_path, "r")), "--set", "data.noise=\"low\"", "--resume",
                 "--no-progress"]) == 0
    before = json.loads((tmp_path / "r" / "config.until-2.json").read_text())
    now = json.loads((tmp_path / "r" / "config.json").read_text())
    assert (before["data"]["noise"], before["run"]["steps"]) == ("none", 2)
    assert (now["data"]["noise"], now["run"]["steps"]) == ("low", 4)


def test_a_setting_added_since_at_its_default_is_not_a_change_of_recipe(tmp_path, tiny_cfg):
    import json
    assert main(["train", str(tiny_cfg(tmp_path, "r")), "--steps", "2", "--no-progress"]) == 0
    path = tmp_path / "r" / "config.json"
    old = json.loads(path.read_text())
    del old["data"]["shear_max"]                      # as written by a version without that setting
    path.write_text(json.dumps(old))
    assert main(["train", str(tiny_cfg(tmp_path, "r")), "--steps", "2", "--resume", "--no-progress"]) == 0
    assert not list((tmp_path / "r").glob("config.until-*.json"))
    assert json.loads(path.read_text())["data"]["shear_max"] == 0.0   # recorded in full from now on


def test_training_keeps_mu_inside_its_clamp(tmp_path, tiny_cfg):
    from recon.models import load_model, save_model
    from recon.unrolled import ModelConfig, UnrolledHQS
    init = UnrolledHQS(ModelConfig(iterations=2, features=8))
    with torch.no_grad():
        init.mu.copy_(torch.tensor([1e-4, 1e4]))     # as a warm start from an unprojected run
    save_model(tmp_path / "init", init)
    assert main(["train", str(tiny_cfg(tmp_path, "m", steps=2)), "--init", str(tmp_path / "init.safetensors"),
                 "--no-progress"]) == 0
    mu = load_model(tmp_path / "m" / "model.safetensors").mu.detach()
    assert bool(((mu >= 1e-2) & (mu <= 1e2)).all()), mu


def test_a_warm_start_records_what_it_started_from(tmp_path, monkeypatch, tiny_run_config, capsys):
    from recon.models import model_card
    from recon.train import read_lineage
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    assert main(["train", str(tiny_run_config(tmp_path / "a.toml", "runs/a", steps=2)), "--no-progress"]) == 0
    assert read_lineage(tmp_path / "runs" / "a") is None                # begun from scratch
    cfg = tiny_run_config(tmp_path / "w.toml", "runs/w", steps=2)
    assert main(["train", str(cfg), "--init", "runs/a/model.safetensors", "--no-progress"]) == 0
    lineage = read_lineage(tmp_path / "runs" / "w")
    assert lineage["parent"] == "a" and lineage["step"] == 2 and lineage["restart"] is True
    assert lineage["hours"] == model_card("runs/a/model.safetensors")["hours"]
    # --init with --resume would silently lose one of the two: refused
    assert main(["train", str(cfg), "--init", "runs/a/model.safetensors", "--resume", "--no-progress"]) == 2
    assert "drop one" in capsys.readouterr().err


def test_refuses_to_overwrite_and_reports_bad_config(tmp_path, capsys, tiny_cfg):
    cfg = tiny_cfg(tmp_path, "c", steps=1)
    assert main(["train", str(cfg), "--no-progress"]) == 0
    assert main(["train", str(cfg), "--no-progress"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="unknown setting"):
        load_config(cfg, ["model.width=3"])
    with pytest.raises(ConfigError, match="no such config"):
        load_config(tmp_path / "none.toml")
    with pytest.raises(ConfigError, match="optim.ema must be in"):
        load_config(cfg, ["optim.ema=1.0"])
    assert main(["train", str(cfg), "--set", "model.prior=\"fancy\"", "--out", str(tmp_path / "d"),
                 "--no-progress"]) == 2
    assert "unknown prior" in capsys.readouterr().err


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_data_parallel_ends_with_identical_weights(tmp_path, tiny_cfg):
    cfg = tiny_cfg(tmp_path, "ddp", steps=3)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), "-m", "lfcam", "train", str(cfg), "--no-progress"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=Path(__file__).parents[2])
    assert r.returncode == 0, r.stderr[-2000:]
    w0 = _weights(tmp_path / "ddp" / "model.safetensors")
    w1 = _weights(tmp_path / "ddp" / "model_rank1.safetensors")
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    # and training moved the weights away from their initial values
    torch.manual_seed(0)
    from recon.unrolled import ModelConfig, UnrolledHQS
    init = UnrolledHQS(ModelConfig(iterations=2, features=8)).state_dict()
    assert any(not torch.equal(init[k], w0[k]) for k in w0)


def test_sigterm_leaves_a_checkpoint(tmp_path, tiny_cfg):
    """A run stopped by SIGTERM (kill, timeout, a scheduler) saves where it was."""
    import signal
    import time

    cfg = tiny_cfg(tmp_path, "t", steps=100000)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    p = subprocess.Popen([sys.executable, "-m", "lfcam", "train", str(cfg), "--no-progress",
                          "--set", "run.ckpt_every=100000", "--set", "run.val_every=100000"],
                         env=env, cwd=Path(__file__).parents[2], stderr=subprocess.PIPE, text=True)
    log = tmp_path / "t" / "log.csv"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and len(log.read_text().splitlines()) > 1):
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    import json

    from safetensors import safe_open
    with safe_open(str(tmp_path / "t" / "checkpoint.safetensors"), "pt") as f:
        assert json.loads(f.metadata()["state"])["step"] >= 10


def test_ccm_and_noise_lists_are_validated(tmp_path):
    cfg = load_config(None, ['data.ccm=["independent", "interpolated"]', 'data.noise=["none", "low"]'])
    assert cfg.data.ccm == ["independent", "interpolated"] and cfg.data.noise == ["none", "low"]
    with pytest.raises(ConfigError, match="CCM"):
        load_config(None, ['data.ccm=["independent", "pinhol"]'])
    with pytest.raises(ConfigError, match="noise"):
        load_config(None, ['data.noise=["none", "loud"]'])


def test_zoom_range_is_validated_and_read_as_a_pair():
    assert load_config(None, ["data.zoom_range=[0.75, 1.33]"]).data.zoom_range == (0.75, 1.33)
    for bad in ("[1.33, 0.75]", "[0, 1]", "[1, 5]", "[1]"):
        with pytest.raises(ConfigError, match="zoom_range"):
            load_config(None, [f"data.zoom_range={bad}"])


def test_checkpoint_keeps_the_optimiser_state_in_one_named_file_beside_it(tmp_path, capsys, tiny_cfg):
    from recon.train import load_checkpoint, save_checkpoint
    from recon.unrolled import ModelConfig, UnrolledHQS

    assert main(["train", str(tiny_cfg(tmp_path, "c")), "--no-progress"]) == 0
    out = tmp_path / "c"
    assert sorted(p.name for p in out.glob("optimizer.*")) == ["optimizer.4.safetensors"]   # older removed
    # the single-file format of earlier checkpoints still resumes to the same state
    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    opt = torch.optim.Adam(model.parameters())
    state = load_checkpoint(out / "checkpoint.safetensors", model, opt)
    from safetensors.torch import save_file
    tensors = {**load_file(str(out / "checkpoint.safetensors")), **load_file(str(out / "optimizer.4.safetensors"))}
    old = tmp_path / "old" / "checkpoint.safetensors"
    old.parent.mkdir()
    from safetensors import safe_open
    with safe_open(str(out / "checkpoint.safetensors"), "pt") as f:
        meta = {k: v for k, v in f.metadata().items() if k != "optimizer_file"}
    save_file(tensors, str(old), metadata=meta)
    model2 = UnrolledHQS(ModelConfig(iterations=2, features=8))
    opt2 = torch.optim.Adam(model2.parameters())
    assert load_checkpoint(old, model2, opt2) == state
    for a, b in zip(opt.state_dict()["state"].values(), opt2.state_dict()["state"].values()):
        assert all(torch.equal(a[k], b[k]) for k in a)
    save_checkpoint(old, model2, opt2, state)                  # re-saved in the two-file form
    assert (old.parent / "optimizer.4.safetensors").is_file()
    (out / "optimizer.4.safetensors").unlink()
    assert main(["train", str(tiny_cfg(tmp_path, "c", steps=6)), "--resume", "--no-progress"]) != 0
    assert "optimizer.4.safetensors is missing" in capsys.readouterr().err


def test_best_weights_are_those_of_the_highest_validation(tmp_path, tiny_cfg):
    import json

    import numpy as np

    from recon.models import load_model
    from recon.train import Validator
    assert main(["train", str(tiny_cfg(tmp_path, "a", steps=8)), "--set", "run.val_every=1",
                 "--no-progress"]) == 0
    rows = [r.split(",") for r in (tmp_path / "a" / "log.csv").read_text().splitlines()[1:]]
    vals = {int(r[0]): float(r[4]) for r in rows if r[4]}
    assert sorted(vals) == list(range(1, 9))
    card = json.loads((tmp_path / "a" / "best.json").read_text())["card"]
    best_step = max(vals, key=vals.get)
    assert card["steps"] == best_step and card["val_psnr"] == pytest.approx(vals[best_step], abs=1e-3)
    # the file holds those weights: validating them again gives that PSNR, not the last one's
    v = Validator("dead-leaves:5:24x24", 1, 0, (5, 5), "RGGB")
    assert v(load_model(tmp_path / "a" / "best.safetensors"), "cpu") == pytest.approx(vals[best_step], abs=1e-3)
    if best_step != 8:
        assert not np.isclose(vals[8], vals[best_step], atol=1e-3)
    # a resumed run keeps the best unless it beats it
    (tmp_path / "a" / "best.json").write_text(json.dumps(dict(json.loads((tmp_path / "a" / "best.json").read_text()),
                                                               card=dict(card, val_psnr=99.0))))
    assert main(["train", str(tiny_cfg(tmp_path, "a", steps=10)), "--set", "run.val_every=1", "--resume",
                 "--no-progress"]) == 0
    assert json.loads((tmp_path / "a" / "best.json").read_text())["card"]["steps"] == best_step


def test_validator_can_leave_the_frame_out():
    from recon.metrics import psnr
    from recon.train import Validator
    from recon.unrolled import ModelConfig, UnrolledHQS
    torch.manual_seed(0)
    model = UnrolledHQS(ModelConfig(iterations=2, features=8, layers=2))
    v = Validator("dead-leaves:5:24x24", 2, 0, (5, 5), "RGGB")
    rec = v.reconstruct(model, "cpu")
    assert rec.shape == v.truth.shape == (5, 5, 24, 24, 3)
    assert v(model, "cpu", crop=1) == pytest.approx(psnr(rec[:, :, 1:-1, 1:-1], v.truth[:, :, 1:-1, 1:-1]), abs=1e-4)
    assert v(model, "cpu", crop=1) != pytest.approx(v(model, "cpu"), abs=1e-3)


def test_bf16_training_follows_fp32_and_resumes_exactly(tmp_path, tiny_cfg):
    """Autocast to bfloat16 changes the arithmetic of the convolutions, not what is learned: the
    losses track the fp32 run's closely, yet differ, and a resumed bf16 run is bit-exact."""
    def losses(out):
        rows = [r.split(",") for r in (tmp_path / out / "log.csv").read_text().splitlines()[1:]]
        return [float(r[2]) for r in rows]

    bf16 = ["--set", "run.precision='bf16'", "--no-progress"]
    assert main(["train", str(tiny_cfg(tmp_path, "fp32")), "--no-progress"]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "bf")), *bf16]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "bf2")), "--steps", "2", *bf16]) == 0
    assert main(["train", str(tiny_cfg(tmp_path, "bf2")), "--resume", *bf16]) == 0
    a, b = losses("fp32"), losses("bf")
    assert len(a) == len(b) >= 2
    assert a != b and max(abs(x - y) / x for x, y in zip(a, b)) < 0.02
    wb, wb2 = _weights(tmp_path / "bf" / "model.safetensors"), _weights(tmp_path / "bf2" / "model.safetensors")
    assert all(torch.equal(wb[k], wb2[k]) for k in wb)
    assert all(v.dtype == torch.float32 for v in wb.values())   # the weights stay fp32


def test_unknown_precision_is_refused(tmp_path, capsys, tiny_cfg):
    assert main(["train", str(tiny_cfg(tmp_path, "p")), "--set", "run.precision='fp8'", "--no-progress"]) != 0
    assert "run.precision must be one of fp32, bf16" in capsys.readouterr().err


def test_bf16_on_a_cpu_without_hardware_bf16_is_warned_about(tmp_path, tiny_cfg, capsys):
    from recon.train import cpu_has_native_bf16, precision_warning
    amx = "processor\t: 0\nflags\t\t: fpu sse avx2 avx512f amx_bf16 amx_tile\n"
    avx2 = "processor\t: 0\nflags\t\t: fpu sse avx2 fma\n"
    assert cpu_has_native_bf16(amx) is True
    assert cpu_has_native_bf16(avx2) is False
    assert cpu_has_native_bf16("no flags here") is None       # unknown: no warning
    cfg = load_config(tiny_cfg(tmp_path, "w"), ["run.precision='bf16'"])
    assert "emulated" in precision_warning(cfg, avx2) and "fp32" in precision_warning(cfg, avx2)
    assert precision_warning(cfg, amx) is None and precision_warning(cfg, "") is None
    assert precision_warning(load_config(tiny_cfg(tmp_path, "f"), []), avx2) is None    # fp32: nothing to say


def test_camera_psi_settings_are_validated():
    cfg = load_config(None, ['data.psi="camera"', "data.camera={view_shift = [7, 9]}",
                             'run.val_ccm="interpolated"', 'run.val_noise="low"'])
    assert cfg.data.psi == "camera" and cfg.data.camera == {"view_shift": [7, 9]}
    for bad in (['data.psi="cam"'], ["data.camera={view_shift = [7, 9]}"],
                ['data.psi="camera"', "data.camera={view_shfit = [7, 9]}"],
                ['run.val_ccm="pinhol"'], ['run.val_noise="loud"']):
        with pytest.raises(ConfigError):
            load_config(None, bad)


def test_validator_through_interpolated_psi_and_exact_noise():
    from recon.train import Validator

    clean = Validator("dead-leaves:5:24x24", 2, 0, (5, 5), "RGGB")
    interp = Validator("dead-leaves:5:24x24", 2, 0, (5, 5), "RGGB", ccm="interpolated")
    noisy = Validator("dead-leaves:5:24x24", 2, 0, (5, 5), "RGGB", ccm="interpolated", noise_spec="low")
    assert not torch.allclose(clean.psi, interp.psi)
    assert torch.equal(interp.psi, noisy.psi)
    d = (noisy.shots - interp.shots).abs()
    assert 1e-4 < float(d.mean()) < 0.05 * float(interp.shots.mean())


def test_a_camera_psi_run_trains_and_records_its_family(tmp_path, tiny_cfg):
    import json

    from recon.train import train

    cfg = load_config(tiny_cfg(tmp_path, "cam", steps=2), ['data.psi="camera"', "data.camera={gain = [0.5, 2.0]}",
                                                           'run.val_ccm="interpolated"', 'run.val_noise="low"'])
    out = train(cfg, progress=False)
    card = json.loads((out / "model.json").read_text())["card"]
    assert card["psi"] == "camera" and card["camera"]["gain"] == [0.5, 2.0] and card["val_ccm"] == "interpolated"


def test_the_card_names_the_real_light_fields_a_run_trains_on(tmp_path, tiny_cfg):
    from recon.train import _card

    for name in ("bikes", "chess", "desk"):
        (tmp_path / "lfs" / name).mkdir(parents=True)
    cfg = load_config(tiny_cfg(tmp_path, "a"), [f'data.train=["{tmp_path / "lfs"}"]'])
    assert _card(cfg, {"step": 3, "hours": 0.1})["train_lightfields"] == ["bikes", "chess", "desk"]
    synthetic = load_config(tiny_cfg(tmp_path, "b"), ["data.train=[]"])
    assert _card(synthetic, {"step": 3, "hours": 0.1})["train_lightfields"] == []
