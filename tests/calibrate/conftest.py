"""Small simulated benches for the calibration tests (sim_device rig + capture plans)."""
from __future__ import annotations

import numpy as np
import pytest

SHAPE = (48, 64)
VIEWS = (3, 3)


def make_sessions(root, model="pinhole", seed=3, repeats=3, n_shots=2, bench_patch=None, shots=True,
                  moved_um=0.0, exposure=None, shots_exposure=0.02, flat_exposure=None, **bench_kw):
    from capture.acquire import acquire
    from capture.plans import calibration_plan, default_positions_um, shots_plan
    from sim_device.rig import open_sim_rig

    out = {}
    with open_sim_rig(shape=SHAPE, views=VIEWS, model=model, seed=seed, **bench_kw) as rig:
        if bench_patch:
            bench_patch(rig.bench)
        pos = default_positions_um(n_shots, rig.mapping)
        out["cal"] = acquire(root / "cal", calibration_plan(pos, VIEWS, repeats=repeats,
                                                             **({} if exposure is None else {"exposure": exposure}),
                                                             flat_exposure=flat_exposure),
                             rig.camera, rig.stage, rig.light, rig.mapping, progress=False, cover=rig.cover,
                             on_frame=rig.on_frame).root
        out["truth"] = rig.bench.truth_calibration(rig.truth_offsets()[0])
        out["led_gain"] = rig.bench.led_gain.copy()
        if shots:
            rig.bench.covered = False
            z = rig.bench.mask_zero_um
            rig.bench.mask_zero_um = (z[0] + moved_um, z[1])       # the mask slipped in its holder
            out["shots"] = acquire(root / "shots", shots_plan(pos, shots_exposure), rig.camera, rig.stage, rig.light,
                                   rig.mapping, progress=False, cover=rig.cover).root
    return out


@pytest.fixture(scope="session")
def pinhole_bench(tmp_path_factory):
    return make_sessions(tmp_path_factory.mktemp("pinhole"), model="pinhole")


def rel_err(psi, truth, bad):
    sel = np.broadcast_to((~bad)[None, None, None, :, :, None] & (truth.psi != 0), psi.shape)
    d = (psi - truth.psi)[sel]
    return float(np.sqrt((d ** 2).mean() / (truth.psi[sel] ** 2).mean()))
