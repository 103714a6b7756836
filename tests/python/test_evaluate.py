"""pb4u.evaluate: the C++ engine and the torch reference give the same rows (the energies are the
torch terms either way), and the command writes its table and JSON rows."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pb4u.data import BuildConfig, Dataset, build
from pb4u.evaluate import main, measure, weight_file
from pb4u.model import ModelConfig, Pb4uModel


@pytest.fixture(scope="module")
def eval_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("eval")
    path = folder / "eval.h5"
    build(BuildConfig(kind="eval", seed=0, garment_types=("tshirt",), levels={1: 800, 2: 1600}, max_frames=6), path)
    torch.manual_seed(0)
    model = Pb4uModel(ModelConfig(latent=16, mgn_layers=1, k_max=8))
    for parameter in model.decoder[-1].parameters():  # a model that moves the garment, not free flight
        torch.nn.init.normal_(parameter, std=0.05)
    with torch.no_grad():
        for n in (model.node_normalizer, model.edge_normalizer, model.world_normalizer):
            n.set_statistics(torch.zeros_like(n.mean), torch.ones_like(n.std))
    checkpoint = folder / "model.pt"
    torch.save({"model": model.state_dict(), "model_config": model.config.to_json(), "step": 1, "log": []}, checkpoint)
    return path, model, checkpoint, folder


def test_engines_agree_on_every_row(eval_set):
    path, model, checkpoint, folder = eval_set
    weights = weight_file(str(checkpoint), folder)
    with Dataset(path) as data:
        garment, motion = data.samples[0]
        torch_row = measure(model, data, garment, motion, 5)
        cpp_row = measure(model, data, garment, motion, 5, weights)
    assert torch_row["finite"] and cpp_row["finite"]
    assert cpp_row["total_loss"] == pytest.approx(torch_row["total_loss"], rel=1e-4, abs=1e-7)
    assert cpp_row["max_stretch"] == pytest.approx(torch_row["max_stretch"], rel=1e-4)
    assert cpp_row["penetration"] == pytest.approx(torch_row["penetration"], abs=1e-3)
    for term, value in torch_row["terms"].items():
        assert cpp_row["terms"][term] == pytest.approx(value, rel=1e-3, abs=1e-7), term
    assert torch_row["total_loss"] != pytest.approx(measure_free_flight(data_path=path), rel=1e-3)


def measure_free_flight(data_path) -> float:
    """The same row for a model that predicts nothing: the test model must differ from it."""
    with Dataset(data_path) as data:
        garment, motion = data.samples[0]
        return measure(Pb4uModel(ModelConfig(latent=16, mgn_layers=1, k_max=8)), data, garment, motion, 5)["total_loss"]


def test_command_writes_table_and_rows(eval_set, tmp_path):
    path, _, checkpoint, _ = eval_set
    out, rows = tmp_path / "RESULTS.md", tmp_path / "rows.json"
    assert main(["--data", str(path), "--model", f"full={checkpoint}", "--model", f"mgn={checkpoint}", "--quick",
                 "--frames", "3", "--json", str(rows), "--out", str(out), "--threads", "1"]) == 0
    table = json.loads(rows.read_text())
    assert {(r["level"], r["variant"]) for r in table} == {(1, "full"), (2, "full"), (1, "mgn"), (2, "mgn")}
    for r in table:
        assert set(r) >= {"level", "variant", "garments", "total_loss", "penetration", "max_stretch"}
        assert np.isfinite(r["total_loss"]) and r["nonfinite"] == 0
    text = out.read_text()
    assert "| Lv1 (" in text and "| Lv2 (" in text and "full" in text and "mgn" in text


def test_refined_rows_lower_the_loss_and_are_named(eval_set, tmp_path):
    # with sweeps after each network step the rollout sits nearer each frame's optimum
    path, model, checkpoint, folder = eval_set
    weights = weight_file(str(checkpoint), folder)
    with Dataset(path) as data:
        garment, motion = data.samples[0]
        alone = measure(model, data, garment, motion, 5, weights)
        refined = measure(model, data, garment, motion, 5, weights, refine=20)
    assert alone["finite"] and refined["finite"]
    assert refined["total_loss"] < alone["total_loss"]
    out = tmp_path / "RESULTS.md"
    assert main(["--data", str(path), "--model", f"full={checkpoint}", "--quick", "--frames", "2", "--out", str(out),
                 "--threads", "1", "--refine", "5"]) == 0
    assert "refined by 5 block descent sweeps" in out.read_text()
    with pytest.raises(SystemExit):
        main(["--data", str(path), "--model", f"full={checkpoint}", "--refine", "5", "--engine", "torch",
              "--out", str(tmp_path / "x.md")])


def test_levels_keep_only_the_levels_asked_for(eval_set, tmp_path):
    path, _, checkpoint, _ = eval_set
    rows = tmp_path / "rows.json"
    assert main(["--data", str(path), "--model", f"full={checkpoint}", "--quick", "--frames", "2", "--levels", "2",
                 "--json", str(rows), "--out", str(tmp_path / "RESULTS.md"), "--threads", "1"]) == 0
    assert {r["level"] for r in json.loads(rows.read_text())} == {2}
    with pytest.raises(SystemExit):
        main(["--data", str(path), "--model", f"full={checkpoint}", "--levels", "three", "--out", str(tmp_path / "x.md")])
