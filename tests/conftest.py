import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)

import pytest  # noqa: E402

# A training run small enough for a test: 2 iterations, F = 8, 16×16 dead-leaves patches.
TINY_RUN = """{header}
[model]
iterations = 2
features = 8
[data]
synthetic_share = 1.0
patch = 16
batch = 2
n_shots = [1, 2]
[optim]
decay_at = [3]
[run]
steps = {steps}
val = "dead-leaves:5:24x24"
val_every = 2
ckpt_every = 2
out = "{out}"
"""


@pytest.fixture
def tiny_run_config():
    """``write(path, out, steps=4, header="# a tiny run") -> path``: writes a tiny training config."""
    def write(path, out, steps=4, header="# a tiny run"):
        path.write_text(TINY_RUN.format(header=header, steps=steps, out=out))
        return path
    return write
