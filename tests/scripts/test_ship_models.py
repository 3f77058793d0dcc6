import sys
from pathlib import Path

import pytest

from recon.train import record_lineage

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))
from ship_models import RECIPES, lineage  # noqa: E402


def _run(runs, name, parent=None, step=0, hours=0.0, restart=False):
    (runs / name).mkdir(parents=True)
    if parent:
        record_lineage(runs / name, parent, step, hours, restart)


def test_a_card_history_follows_forks_and_warm_starts_back_to_scratch(tmp_path):
    _run(tmp_path, "base")                                               # from scratch
    _run(tmp_path, "mid", "base", 100, 0.5, restart=True)                # warm-started from base at 100
    _run(tmp_path, "wide", "mid", 300, 1.25, restart=True)               # grown from mid at its step 300
    _run(tmp_path, "fork", "wide", 40, 0.1)                              # forked from wide at 40
    assert lineage("base", tmp_path) is None
    text = lineage("fork", tmp_path)
    assert text.startswith("base to step 100 (0.50 h), then mid to step 300 (1.25 h), then wide to step 40, "
                           "then fork;")
    # steps count from the latest warm start; what came before it is summed
    assert text.endswith("count from the start of wide, which followed 1.75 h of earlier training")


def test_a_fork_of_a_scratch_run_has_no_offset_and_uses_the_recipes(tmp_path):
    _run(tmp_path, "cf-hqs-n23")
    _run(tmp_path, "cf-hqs-n3-anneal", "cf-hqs-n23", 11128, 5.2)
    assert lineage("cf-hqs-n3-anneal", tmp_path) == (
        f"{RECIPES['cf-hqs-n23']} to step 11128, then {RECIPES['cf-hqs-n3-anneal']}")


def test_every_inference_setting_is_a_parameter_free_model_setting_and_is_described():
    from recon.unrolled import ModelConfig, UnrolledHQS
    from ship_models import INFERENCE, INFERENCE_KEYS, SHIPS, inference_text
    shipped = {name for name, *_ in SHIPS}
    for name, settings in INFERENCE.items():
        assert name in shipped and set(settings) <= set(INFERENCE_KEYS)
        UnrolledHQS(ModelConfig(iterations=1, features=2, **settings))    # known fields, valid values
        text = inference_text(settings)
        assert all(f"`{key}`" in text for key in settings)


def test_a_card_says_when_a_run_had_no_dead_leaves_and_what_its_parent_had(tmp_path):
    import json

    from ship_models import data_text
    _run(tmp_path, "mix")
    (tmp_path / "mix" / "config.json").write_text(json.dumps({"data": {"synthetic_share": 0.25}}))
    _run(tmp_path, "real", "mix", 500, 1.0)
    assert data_text({"synthetic_share": 0.25}, tmp_path / "mix") == " + dead leaves, share 0.25"
    text = data_text({"synthetic_share": 0.0}, tmp_path / "real")
    assert "no dead leaves in this run" in text and "from mix" in text and text.endswith("share 0.25")
    # a second real-only leg names the first one and still finds the share before it
    (tmp_path / "real" / "config.json").write_text(json.dumps({"data": {"synthetic_share": 0}}))
    _run(tmp_path, "real2", "real", 900, 2.0)
    text = data_text({"synthetic_share": 0.0}, tmp_path / "real2")
    assert "last legs (from real on)" in text and "from mix" in text and text.endswith("share 0.25")
    _run(tmp_path, "scratch")        # no parent to ask
    assert data_text({"synthetic_share": 0}, tmp_path / "scratch") == ", no dead leaves"


def test_the_card_names_the_views_the_patches_came_from():
    from ship_models import views_text
    assert views_text({"angular_windows": False}) == "central 5×5 views"
    assert views_text({}) == "central 5×5 views"          # cards from before the option
    assert "windows" in views_text({"angular_windows": True})
    assert "shear" not in views_text({"angular_windows": True, "shear_max": 0.0})
    assert "U(−1, 1) px per view step" in views_text({"angular_windows": True, "shear_max": 1.0})
    assert "50% of the patches refocused" in views_text({"shear_max": 1.0, "shear_prob": 0.5})
    assert "log-U(0.75, 1.33)" in views_text({"zoom_range": [0.75, 1.33]})


def _table(rows):
    """A bench table's text: a comment line, then the csv of ``rows`` (recon.bench.rows)."""
    import csv
    import io

    from recon import bench
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=bench.CSV_COLUMNS)
    w.writeheader()
    w.writerows(bench.rows(rows))
    return "# 2026-01-01 00:00 UTC, some CPU, threads=1, clock=cpu\n" + out.getvalue()


def test_front_rows_merge_in_place_of_the_models_earlier_rows_and_the_front_is_recomputed():
    from recon.bench import Configuration, Result
    from ship_models import merge_front

    def res(scene, n, label, psnr, s, model=None):
        return Result(Configuration(label, "cf-hqs" if model else "min-norm", model, 1 if model else None,
                                    0 if model else None, None, n), psnr, 0.5, s / 100, s, scene, (5, 5, 48, 64), 1, "cpu")
    old = [res("A", 3, "min-norm", 5.0, 0.4), res("A", 3, "big ×1", 32.0, 8.0, "big"),
           res("B", 3, "min-norm", 7.0, 0.4), res("B", 3, "big ×1", 23.0, 8.0, "big"), res("A", 1, "min-norm", 4.0, 0.2)]
    text = _table(old)
    first, rest = text.split("\n", 1)
    assert merge_front(text, [], "# none (N = 3)") == f"{first}\n# none (N = 3)\n{rest}"   # byte for byte
    draft = [res("A", 3, "small ×1", 20.0, 1.0, "small"), res("B", 3, "small ×1", 16.0, 1.0, "small")]
    once = merge_front(text, draft, "# small rows (N = 3) added today")
    rows = read_csv_text(once)
    assert [r["label"] for r in rows] == ["min-norm", "big ×1", "small ×1", "min-norm", "big ×1", "small ×1", "min-norm"]
    assert [r["on_front"] for r in rows if r["label"] == "small ×1"] == ["1", "1"]   # faster than big, above min-norm
    assert once.splitlines()[:2] == ["# 2026-01-01 00:00 UTC, some CPU, threads=1, clock=cpu",
                                     "# small rows (N = 3) added today"]
    # measured again (now slower than big and worse): replaced, not duplicated, and off the front
    again = merge_front(once, [res("A", 3, "small ×1", 19.0, 9.0, "small")], "# small rows (N = 3) added later")
    rows = read_csv_text(again)
    assert [r["label"] for r in rows].count("small ×1") == 2
    assert next(r for r in rows if r["scene"] == "A" and r["label"] == "small ×1")["on_front"] == "0"
    assert [ln for ln in again.splitlines() if ln.startswith("#")][1:] == ["# small rows (N = 3) added later"]


def read_csv_text(text):
    """The rows of a bench table's text, comment lines skipped (as recon.bench.read_csv)."""
    import csv
    return list(csv.DictReader(ln for ln in text.splitlines() if not ln.startswith("#")))


@pytest.mark.parametrize("name, n, teacher", [("draft-n3", 3, "cf-hqs-n3"), ("draft-n1", 1, "cf-hqs-n1")])
def test_the_shipped_draft_rung_loads_and_its_card_gives_its_time_and_validation(name, n, teacher):
    import json

    from recon.models import WEIGHTS_DIR, load_model
    from ship_models import FRONT_FILES, RUNGS, SHIPS
    assert (name, name, n, "best") in SHIPS and RUNGS[name] == "draft"
    model = load_model(name)
    assert (model.config.iterations, model.config.features, model.config.layers) == (2, 24, 3)
    path = WEIGHTS_DIR / f"{name}.safetensors"
    assert path.stat().st_size < 1_000_000
    card = json.loads(path.with_suffix(".json").read_text())["card"]
    assert card["rung"] == "draft" and card["anytime_loss"] and card["n_shots"] == [n]
    assert card["recipe"] == {"config": f"configs/{name}.toml", "parent": None, "steps": card["steps"],
                              "teacher": teacher, "distill": 0.5}
    t = card["seconds_per_lf"]
    assert t["shape"] == [5, 5, 376, 541] and t["threads"] == 1 and t["repeats"] >= 3 and t["n_shots"] == n
    assert 0 < t["cpu_s"] <= t["wall_s"] * 1.05 and len(t["load_average"]) == 2
    assert 5 < card["val_psnr_begonia"] < 40 and abs(card["val_psnr_begonia"] - card["val_psnr"]) < 0.05
    # its rows in the shipped front, both scenes, its N only, and the docs copy is the same table
    text = (ROOT / FRONT_FILES[0]).read_text()
    rows = [r for r in read_csv_text(text) if r["model"] == name]
    assert {(r["scene"], r["n_shots"]) for r in rows} == {("Begonia", str(n)), ("dead leaves 1", str(n))}
    assert any(ln.startswith(f"# {name} rows (N = {n}) added") for ln in text.splitlines())
    assert (ROOT / FRONT_FILES[1]).read_text() == text


def test_redraw_draws_the_chart_from_the_saved_table_every_row_a_point(tmp_path):
    from recon import bench
    from ship_models import redraw_chart

    table = tmp_path / "bench.csv"
    table.write_text(ROOT.joinpath("docs/results/bench.csv").read_text())
    rows = bench.read_csv(table)
    drawn = redraw_chart(table, tmp_path / "chart.png")
    assert (tmp_path / "chart.png").stat().st_size > 10_000
    panels = {(r["scene"], int(r["n_shots"])) for r in rows}
    assert set(drawn) == panels
    assert any(panel["ladder"] for panel in drawn.values())
    # the ladder of each panel is drawn from that panel's rows of the table
    for (scene, n), panel in drawn.items():
        labels = {r["label"] for r in rows if r["scene"] == scene and int(r["n_shots"]) == n}
        assert {res.config.label for _, res in panel["ladder"]} <= labels


def _tiny_learned_run(runs, name="tiny-learned", seed=3):
    """A run folder holding a tiny model with learned optics as training saves one (best.*,
    config.json, log.csv), its CFA tile made far from Bayer (one filter dark in every colour)."""
    import json

    import torch

    from optics.learned import LearnedOptics
    from recon.models import save_model
    from recon.unrolled import ModelConfig, UnrolledHQS

    torch.manual_seed(0)
    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    model.optics = LearnedOptics("interpolated", seed=seed)
    model.optics.mask.fit_uniform_(5, seed=seed)
    with torch.no_grad():
        model.optics.cfa.tile[0, 0] = 0.0
    run = runs / name
    run.mkdir(parents=True)
    card = {"steps": 4, "hours": 0.01, "train": ["dead-leaves"], "synthetic_share": 1.0, "n_shots": [3],
            "ccm": "interpolated", "cfa": "RGGB", "noise": "g=0.33", "val_noise": "g=0.33",
            "optics": model.optics.to_json(), "entropy_weight": 0.01, "val_psnr": 10.0}
    save_model(run / "best", model, card)
    (run / "config.json").write_text(json.dumps({
        "optim": {"lr": 1e-3, "decay_at": [], "decay": 0.1}, "data": {"batch": 2, "patch": 16, "gamma_range": [0.6, 1.0]},
        "run": {}}))
    (run / "log.csv").write_text("step,hours,loss,lr,val_psnr\n2,0.005,0.1,0.001,9.5\n4,0.01,0.1,0.001,10.0\n")
    return run, model


def test_a_learned_optics_model_ships_with_its_optics_files_and_a_card_of_its_noisy_validation(tmp_path):
    import csv
    import json
    import re

    import cv2
    import numpy as np
    import torch

    from recon.models import load_model
    from recon.train import Validator
    from ship_models import OPTICS_SENSOR, OPTICS_TRAVEL_PX, OPTICS_VIEWS, ship_learned
    from sim_device.bench import Bench

    run, model = _tiny_learned_run(tmp_path / "runs")
    weights, cards, val = tmp_path / "weights", tmp_path / "docs" / "models", "dead-leaves:5:24x32"
    # a gain far below the run's 0.33, so that the noise moves even this untrained model's PSNR
    card = ship_learned("tiny-learned", "tiny-learned", 3, 0.02, "best", val, runs=tmp_path / "runs",
                        weights_dir=weights, cards=cards)
    shipped = load_model(weights / "tiny-learned.safetensors")
    assert torch.equal(shipped.optics.cfa.tile, model.optics.cfa.tile)

    # the validation is the exact Eq. 36 noise at g through the model's own optics, not noiseless and
    # not Bayer: the same protocol measured here gives the card's figure, the others do not
    def measured(**kw):
        v = Validator(val, 3, 0, (5, 5), "RGGB", **kw)
        return v(shipped.eval(), "cpu")
    own = measured(ccm="interpolated", noise_spec="g=0.02", optics=shipped.optics)
    assert card["val_psnr_begonia"] == pytest.approx(own, abs=1e-3)
    assert abs(measured(ccm="interpolated", noise_spec="none", optics=shipped.optics) - own) > 0.05
    assert abs(measured(ccm="interpolated", noise_spec="g=0.02") - own) > 0.05
    assert card["val_protocol"] == {"noise": "g=0.02", "exact": True, "ccm": "interpolated", "seed": 0, "optics": "own"}

    # the optics files: export-optics' output for the simulated bench's sensor, the PNG small
    folder = weights / "tiny-learned-optics"
    rows = list(csv.DictReader((folder / "cfa.csv").open()))
    tile = np.array([[float(r[c]) for c in "RGB"] for r in rows]).reshape(4, 4, 3)
    assert np.allclose(tile, model.optics.cfa.tile.detach().numpy(), atol=1e-6) and tile[0, 0].max() == 0
    side = json.loads((folder / "mask.json").read_text())
    bench = Bench(shape=OPTICS_SENSOR, views=(OPTICS_VIEWS, OPTICS_VIEWS), optics=shipped.optics, optics_seed=0)
    assert side["shape_px"] == list(bench.mask_shape) and side["sized_for"]["stage_travel_px"] == OPTICS_TRAVEL_PX
    png = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and np.abs(png[..., ::-1] / 65535 - bench.mask.numpy()).max() < 1e-6
    assert (folder / "mask.png").stat().st_size < 1_000_000

    # the card: its noisy figure, the optics' statistics, the throughput, links that reach the files
    stats = card["optics_statistics"]
    t = shipped.optics.transmittance()
    assert stats["device_transmittance"] == pytest.approx(t["device"], rel=0.03)
    assert stats["throughput_vs_bayer_uniform"] == pytest.approx(t["device"] * 6, rel=0.03)
    assert stats["cfa_tile"][0][0] == [0.0, 0.0, 0.0] and len(stats["mask_std"]) == 3
    text = (cards / "tiny-learned.md").read_text()
    assert f"**{card['val_psnr_begonia']:.2f} dB**" in text and "exact Eq. 36 noise at g = 0.02" in text
    assert f"{stats['throughput_vs_bayer_uniform']:.2f}×" in text and "| 0 | 0.000 / 0.000 / 0.000 |" in text
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert {Path(lk).name for lk in links} >= {"cfa.csv", "mask.png", "mask.json"}
    assert all((cards / lk).resolve().is_file() for lk in links)
    assert "| 4 | 0.01 | 10.00 |" in text
    saved = json.loads((weights / "tiny-learned.json").read_text())["card"]
    assert saved["optics_files"]["folder"] == "tiny-learned-optics" and saved["shipped_as"] == "tiny-learned"


def test_every_learned_optics_entry_names_a_gain_and_a_run_with_a_config():
    from ship_models import LEARNED, SHIPS
    names = {name for name, *_ in SHIPS}
    for name, run, n, gain, file in LEARNED:
        assert name not in names and n >= 1 and 0 < gain <= 4 and file in ("best", "model")
        assert (ROOT / "configs" / f"{run}.toml").is_file() or (ROOT / "runs" / run / "config.json").is_file()


def test_a_card_names_the_light_fields_its_run_recorded_and_only_the_folder_otherwise():
    from ship_models import lightfields_text

    assert lightfields_text({"train_lightfields": ["bikes_4", "translucent"]}) == "2 real light fields: bikes_4, translucent"
    assert lightfields_text({"train": ["../data"]}) == "the real light fields of that folder"


def test_a_run_warm_started_from_a_model_file_names_it_by_its_shipped_name(tmp_path):
    from recon.models import WEIGHTS_DIR
    from ship_models import lineage, recipe

    _run(tmp_path, "warm", str(WEIGHTS_DIR / "cf-hqs-n3-noiseless.safetensors"), 1250, 1.29, restart=True)
    text = lineage("warm", tmp_path)
    assert text.startswith("the shipped cf-hqs-n3-noiseless to step 1250 (1.29 h), then warm;") and "/" not in text
    assert recipe("warm", {"steps": 250}, tmp_path)["parent"] == "cf-hqs-n3-noiseless"
    _run(tmp_path, "other", str(tmp_path / "elsewhere" / "init.safetensors"), 40, 0.1, restart=True)
    assert lineage("other", tmp_path).startswith("init.safetensors to step 40 (0.10 h), then other;")
    assert recipe("other", {}, tmp_path)["parent"] == "init.safetensors"


def test_every_model_of_the_ladder_is_a_rung_whose_card_gets_its_time():
    from recon.bench import LADDER, ladder_models
    from ship_models import RUNGS, SHIPS

    shipped = {name for name, *_ in SHIPS}
    for n in (1, 2, 3):
        for rung in LADDER:
            model = ladder_models(n)[rung]
            assert RUNGS[model] == rung and model in shipped
