"""A learned-optics model at its initialisation: a network with learned optics as training starts them.

    .venv/bin/python scripts/initial_optics_model.py --init cf-hqs-n3 --out /tmp/learned-init-n3

copies the network of ``--init`` unchanged and attaches :class:`optics.learned.LearnedOptics` as
``lfcam train`` does for ``data.optics = "learned"`` (seed ``--seed``, the CFA tile U(0, 1), the mask
distribution fitted to U(0, 1)³ for ``--mask-init-steps`` steps), saved as training saves a model:
``OUT.safetensors`` (the network's tensors and ``optics.*``) and ``OUT.json`` (the card names the
optics, 0 optics steps and ``"untrained_optics": true``). For the bench commands (``lfcam capture
--optics``, ``lfcam demo --optics``, ``lfcam export-optics``) while no trained learned-optics model
exists: its figures are those of untrained optics, not of the paper's learned ones.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--init", default="cf-hqs-n3", help="network to copy: a shipped name or a model file (default cf-hqs-n3)")
    p.add_argument("--out", required=True, help="output path (OUT.safetensors and OUT.json)")
    p.add_argument("--ccm", default="interpolated", choices=("independent", "pinhole", "interpolated"),
                   help="the CCM model the optics are seen through (data.ccm; default interpolated)")
    p.add_argument("--seed", type=int, default=0, help="seed of the optics (run.seed; default 0)")
    p.add_argument("--mask-init-steps", type=int, default=300, help="data.mask_init_steps (default 300)")
    a = p.parse_args(argv)

    import torch

    from optics.learned import LearnedOptics
    from recon.models import ModelError, load_model, model_card, save_model

    torch.set_num_threads(1)
    try:
        model = load_model(a.init)
    except ModelError as e:
        print(f"initial_optics_model: {e}", file=sys.stderr)
        return 2
    if hasattr(model, "optics"):
        del model.optics
    torch.manual_seed(a.seed)
    optics = LearnedOptics(a.ccm, seed=a.seed)
    h = optics.mask.fit_uniform_(a.mask_init_steps, seed=a.seed) if a.mask_init_steps else float("nan")
    model.optics = optics
    card = {k: v for k, v in model_card(a.init).items() if k not in ("optics", "entropy_weight")}
    card.update(optics=optics.to_json(), untrained_optics=True, optics_steps=0, network_from=str(a.init),
                mask_init_steps=a.mask_init_steps, mask_entropy_nats=round(h, 4))
    save_model(Path(a.out), model, card)
    t = optics.transmittance()
    print(f"wrote {Path(a.out).with_suffix('.safetensors')} (+ .json): network of {a.init}, initial learned optics "
          f"({a.ccm}, seed {a.seed}; CFA mean {t['cfa']:.3f}, mask mean {t['mask']:.3f}, entropy {h:.3f} nats)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
