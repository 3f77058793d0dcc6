"""lfcam bench: the command end to end at a tiny size, and its refusals."""
import importlib.util
import json

import pytest

from lfcam.cli import main
from recon import bench

TINY = ["--shots", "1", "--quick", "--size", "32x40", "--threads", "1", "--no-progress"]


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "b"
    assert main(["bench", "dead-leaves:2", *TINY, "--methods", "min-norm,hqs-tv,cf-hqs", "--out", str(out)]) == 0
    return out


def test_bench_writes_csv_json_chart_and_page(out, capsys):
    assert {p.name for p in out.iterdir()} == {"bench.csv", "bench.json", "speed_accuracy.png", "bench.html"}
    rows = bench.read_csv(out / "bench.csv")
    assert tuple(rows[0]) == bench.CSV_COLUMNS
    expected = [c.label for c in bench.configurations(1, quick=True) if c.method in ("min-norm", "hqs-tv", "cf-hqs")]
    assert [r["label"] for r in rows] == expected
    assert {r["scene"] for r in rows} == {"dead leaves 2"} and {r["height"] for r in rows} == {"32"}
    assert all(float(r["seconds_per_lf"]) > float(r["seconds"]) > 0 for r in rows)
    front = [r for r in rows if r["on_front"] == "1"]
    assert front and any(r["method"] == "cf-hqs" for r in front)
    learned = max(float(r["psnr"]) for r in rows if r["method"] == "cf-hqs")
    assert learned > float(next(r["psnr"] for r in rows if r["method"] == "min-norm")) + 5
    doc = json.loads((out / "bench.json").read_text())
    assert doc["threads"] == 1 and doc["machine"] == bench.machine() and len(doc["results"]) == len(rows)
    page = (out / "bench.html").read_text()
    assert "data:image/png;base64," in page and "hqs-tv" in page and "http" not in page.replace("http-equiv", "")


def test_bench_refuses_a_non_empty_out_and_keeps_it(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    assert main(["bench", "dead-leaves:2", *TINY, "--out", str(tmp_path)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize("args, message", [
    (["--shots", "0"], "at least 1"), (["--shots", "a"], "bad --shots"), (["--size", "3x3"], "size"),
    (["--methods", "magic"], "unknown method"), (["sample", "--size", "400x40"], "smaller"),
])
def test_bench_bad_options_are_one_line_errors(tmp_path, capsys, args, message):
    base = ["bench", *TINY]
    assert main([*base, *args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_stability_flag_says_clearly_when_the_sweeps_are_missing(tmp_path, capsys, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "recon.stability" else real(name, *a))
    assert main(["bench", "--stability", *TINY, "--out", str(tmp_path / "s")]) == 2
    assert "not part of this build" in capsys.readouterr().err


def test_bench_renders_its_shots_through_learned_optics(tmp_path, capsys):
    from optics.learned import LearnedOptics
    from recon.models import save_model
    from recon.unrolled import ModelConfig, UnrolledHQS

    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    model.optics = LearnedOptics("pinhole", seed=1)
    save_model(tmp_path / "learned", model, {"optics": model.optics.to_json(), "n_shots": [1]})
    m = str(tmp_path / "learned.safetensors")
    runs = []
    for extra in ([], ["--optics", m]):
        out = tmp_path / f"b{len(runs)}"
        assert main(["bench", "dead-leaves:2", *TINY, "--methods", "min-norm", *extra, "--out", str(out)]) == 0
        runs.append(float(bench.read_csv(out / "bench.csv")[0]["psnr"]))
    assert "shots through the learned optics" in capsys.readouterr().out
    assert runs[0] != runs[1]                                    # other shots, another min-norm result
    assert main(["bench", *TINY, "--optics", m, "--save-front", "--out", str(tmp_path / "c")]) == 2
    assert "--save-front" in capsys.readouterr().err
