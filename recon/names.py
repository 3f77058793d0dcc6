"""Names of the reconstruction methods and shipped models, importable without torch.

The command line builds its ``--help`` and choices from these; :mod:`recon.methods`,
:mod:`recon.symmetry` and :mod:`recon.models` use the same values. Shipped models are
found by their cards (``recon/weights/NAME.json``), read as JSON only.
"""
from __future__ import annotations

import json
from pathlib import Path

LEARNED = ("cf-hqs", "ss-hqs")        # unrolled HQS with a trained prior: need weights
CLASSICAL = ("min-norm", "hqs-tv")    # need no weights
METHODS = LEARNED + CLASSICAL

# self-ensemble sizes: averages over this many flips/transposes of the problem (recon.symmetry)
ENSEMBLE_SIZES = (1, 2, 4, 8)

# files lfcam reconstruct --format can write (recon.pipeline.write_outputs)
OUTPUT_FORMATS = ("npz", "png16", "tiff", "h5")

WEIGHTS_DIR = Path(__file__).parent / "weights"


def shipped_models() -> list[str]:
    """Names of the models shipped in ``recon/weights`` (a ``.safetensors`` file each)."""
    return sorted(p.stem for p in WEIGHTS_DIR.glob("*.safetensors")) if WEIGHTS_DIR.is_dir() else []


def shipped_cards() -> dict[str, dict]:
    """``{name: card}`` of every shipped model, from its JSON file (``{}`` where it has none)."""
    cards = {}
    for name in shipped_models():
        try:
            cards[name] = json.loads((WEIGHTS_DIR / f"{name}.json").read_text()).get("card", {})
        except (OSError, json.JSONDecodeError):
            cards[name] = {}
    return cards
