"""scripts/experiments_table.py on a temporary runs/ tree: parents, steps and the fork's own best."""
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))
from experiments_table import FINDINGS, ships, table  # noqa: E402


def _run(runs, name, rows, val_shots=1, lineage=None):
    d = runs / name
    d.mkdir(parents=True)
    (d / "log.csv").write_text("step,hours,loss,lr,val_psnr\n" + "".join(f"{s},0.1,0.02,0.001,{v}\n" for s, v in rows))
    (d / "config.json").write_text(json.dumps({"run": {"val_shots": val_shots}}))
    if lineage:
        (d / "lineage.json").write_text(json.dumps(lineage))


def test_a_fork_reports_its_parent_and_its_own_best(tmp_path):
    runs = tmp_path / "runs"
    _run(runs, "cf-hqs-n23", [(100, "29.0"), (200, "30.5"), (300, "")], val_shots=3)
    # a fork's log begins with its parent's rows: its best must come from after the fork
    _run(runs, "cf-hqs-n3-anneal", [(100, "29.0"), (200, "30.5"), (300, ""), (400, "30.1"), (500, "30.2")],
         val_shots=3, lineage={"parent": "cf-hqs-n23", "step": 300, "hours": 1.0, "restart": False})
    _run(runs, "cf-hqs-n1-k12", [(250, "27.9")], lineage={"parent": "cf-hqs-n1-real-aw", "step": 28250,
                                                           "hours": 10.0, "restart": True})
    lines = {ln.split(" | ")[0]: ln for ln in table(runs).splitlines() if ln.startswith("| `")}
    assert lines["| `cf-hqs-n23`"].split(" | ")[1:4] == ["–", "300", "30.50 dB @ 200, N = 3"]
    assert lines["| `cf-hqs-n3-anneal`"].split(" | ")[1:4] == ["cf-hqs-n23 @ 300", "500", "30.20 dB @ 500, N = 3"]
    assert lines["| `cf-hqs-n1-k12`"].split(" | ")[1:4] == ["cf-hqs-n1-real-aw @ 28250 (warm start)", "250",
                                                           "27.90 dB @ 250, N = 1"]
    assert FINDINGS["cf-hqs-n3-anneal"] in lines["| `cf-hqs-n3-anneal`"]


def test_every_shipped_run_has_a_finding():
    shipped = ships()
    assert len(shipped) == 10 and all(run in FINDINGS for run in shipped)
    assert shipped["draft-n3"] == "draft-n3"
