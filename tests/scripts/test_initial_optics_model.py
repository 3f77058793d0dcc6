import json

import torch

from recon.models import load_model, load_optics, save_model
from recon.unrolled import ModelConfig, UnrolledHQS
from scripts.initial_optics_model import main


def test_the_network_is_copied_and_the_optics_start_as_training_starts_them(tmp_path, capsys):
    from optics.learned import LearnedOptics

    net = UnrolledHQS(ModelConfig(iterations=2, features=8))
    save_model(tmp_path / "net", net, {"n_shots": [3], "steps": 40})
    assert main(["--init", str(tmp_path / "net.safetensors"), "--out", str(tmp_path / "init"), "--seed", "2",
                 "--mask-init-steps", "5"]) == 0
    model = load_model(tmp_path / "init.safetensors")
    for (k, v), w in zip(net.state_dict().items(), (model.state_dict()[k] for k in net.state_dict())):
        assert torch.equal(v, w), k
    want = LearnedOptics("interpolated", seed=2)
    want.mask.fit_uniform_(5, seed=2)
    got = load_optics(tmp_path / "init.safetensors")
    assert torch.equal(got.cfa.tile, want.cfa.tile)
    for p, q in zip(got.mask.parameters(), want.mask.parameters()):
        assert torch.equal(p, q)
    card = json.loads((tmp_path / "init.json").read_text())["card"]
    assert card["untrained_optics"] is True and card["optics_steps"] == 0 and card["n_shots"] == [3]
    assert "initial learned optics" in capsys.readouterr().out
