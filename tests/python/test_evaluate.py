"""pb4u.evaluate: the C++ engine and the torch reference give the same rows (the energies are the
torch terms either way), and the command writes its table and JSON rows."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pb4u.data import BuildConfig, Dataset, build
from pb4u.evaluate import main, measure, read_rows, weight_file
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


def test_rows_resume_and_merge_across_processes(eval_set, tmp_path, capsys):
    path, _, checkpoint, _ = eval_set
    common = ["--data", str(path), "--quick", "--frames", "2", "--threads", "1", "--out", str(tmp_path / "x.md")]
    kept_a, kept_b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    assert main(common + ["--model", f"full={checkpoint}", "--rows", str(kept_a)]) == 0
    assert main(common + ["--model", f"mgn={checkpoint}", "--rows", str(kept_b)]) == 0
    first = kept_a.read_text().splitlines()
    assert len(first) == 2 and all(json.loads(line)["variant"] == "full" for line in first)
    with open(kept_a, "a") as cut:   # a process stopped while it wrote its line
        cut.write('{"variant": "full", "garm')
    capsys.readouterr()
    assert main(common + ["--model", f"full={checkpoint}", "--rows", str(kept_a)]) == 0
    assert '"garment"' not in capsys.readouterr().out   # both rollouts were kept: none ran again
    assert kept_a.read_text().splitlines()[:2] == first
    assert main(common + ["--model", f"no_update_scaling={checkpoint}", "--rows", str(kept_a)]) == 0
    assert len(read_rows([kept_a])) == 4   # the rows after the cut line start on a line of their own
    out, table = tmp_path / "RESULTS.md", tmp_path / "table.json"
    assert main(["--from-rows", str(kept_a), str(kept_b), "--out", str(out), "--json", str(table)]) == 0
    assert {(r["level"], r["variant"], r["rollouts"]) for r in json.loads(table.read_text())} == {
        (1, "full", 1), (2, "full", 1), (1, "mgn", 1), (2, "mgn", 1), (1, "no_update_scaling", 1),
        (2, "no_update_scaling", 1)}
    text = out.read_text()
    assert "6 rollouts, merged with" in text and f"mgn={checkpoint}" in text and "| Lv2 (" in text
    # --variants: only the named ones, mgn's rows published as full
    assert main(["--from-rows", str(kept_a), str(kept_b), "--variants", "mgn=full,no_update_scaling", "--out", str(out),
                 "--json", str(table)]) == 0
    assert {(r["level"], r["variant"]) for r in json.loads(table.read_text())} == {
        (1, "full"), (2, "full"), (1, "no_update_scaling"), (2, "no_update_scaling")}
    assert "measured as mgn" in out.read_text()
    assert main(["--from-rows", str(kept_a), "--variants", "sideways", "--out", str(out)]) == 1
    with pytest.raises(SystemExit):
        main(common + ["--model", f"full={checkpoint}", "--variants", "full"])   # only with --from-rows
    refined = tmp_path / "refined.jsonl"
    assert main(common + ["--model", f"full={checkpoint}", "--rows", str(refined), "--refine", "2"]) == 0
    assert main(["--from-rows", str(kept_a), str(refined), "--out", str(out)]) == 1   # 0 and 2 sweeps mixed
    (tmp_path / "empty.jsonl").write_text("")
    assert main(["--from-rows", str(tmp_path / "empty.jsonl"), "--out", str(out)]) == 1
    with pytest.raises(SystemExit):
        main(["--out", str(out)])   # neither rollouts to run nor rows to merge


def test_paired_comparison_tells_better_worse_and_undecided_apart(tmp_path):
    from pb4u.evaluate import paired, write_markdown, summarise
    rows = []
    for k, motion in enumerate(["walk", "raise", "spin", "bow", "jump", "turn"]):
        base = 0.05 + 0.01 * k   # rollouts differ far more than the models
        losses = {"full": base, "no_propagation_control": base + 0.002,          # full better on every rollout
                  "no_update_scaling": base - 0.003,                              # full worse on every rollout
                  "mgn": base + (0.004 if k % 2 else -0.004)}                     # either way
        for variant, loss in losses.items():
            rows.append({"set": "project", "level": 3, "garment": "tshirt/lv3", "motion": motion, "variant": variant,
                         "total_loss": loss, "finite": True, "penetration": 0.0, "max_stretch": 1.1,
                         "triangles": 100, "K": 4})
    for variant in ("full", "no_propagation_control", "no_update_scaling", "mgn"):   # full blew up here: no pair
        rows.append(dict(rows[-1], motion="fell", variant=variant, total_loss=float("nan") if variant == "full" else 0.1,
                         finite=variant != "full"))
    got = {c["ablation"]: c for c in paired(rows)}
    assert set(got) == {"no_propagation_control", "no_update_scaling", "mgn"}
    npc, nus, mgn = got["no_propagation_control"], got["no_update_scaling"], got["mgn"]
    assert npc["rollouts"] == 6 and npc["full_better"] == 6
    assert npc["mean_difference"] == pytest.approx(-0.002) and npc["high"] < 0
    assert nus["full_better"] == 0 and nus["low"] > 0
    assert mgn["full_better"] == 3 and mgn["low"] < 0 < mgn["high"]
    assert paired(rows) == paired(rows)   # a fixed seed: the same document every time
    out = tmp_path / "RESULTS.md"
    write_markdown(out, summarise([r for r in rows if r["finite"]]),
                   {"date": "d", "machine": "m", "command": "c", "models": "x", "training": "t", "refine": 20},
                   paired(rows))
    text = out.read_text()
    assert "## Paired comparison" in text
    assert "| project | Lv3 | no_update_scaling | 6 |" in text and "full worse" in text
    assert "full better on 1, worse on 1, not distinguished on 1" in text
