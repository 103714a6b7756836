"""pb4u.gates (tools/model_gates.py) on a tiny model: the fast gates are measured, every gate is in the JSON
with a target and a value or "not measured", and each pass flag follows from its checks (a gate
not measured never passes)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pb4u.data import BuildConfig, build
from pb4u.model import ModelConfig, Pb4uModel

FAST = ("free_fall_gap", "falling_gap", "stretch_gap", "shirt_fall_distance", "shirt_fall_stretch")


@pytest.fixture(scope="module")
def gates(root):
    import pb4u.gates
    return pb4u.gates


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny model's checkpoint (a moving decoder, identity normalisers) and a training set whose
    t-shirt is at 400 triangles (the gates' lv0 for this test)."""
    folder = tmp_path_factory.mktemp("gates")
    torch.manual_seed(0)
    model = Pb4uModel(ModelConfig(latent=16, mgn_layers=1, k_max=8))
    for parameter in model.decoder[-1].parameters():
        torch.nn.init.normal_(parameter, std=0.05)
    with torch.no_grad():
        for n in (model.node_normalizer, model.edge_normalizer, model.world_normalizer):
            n.set_statistics(torch.zeros_like(n.mean), torch.ones_like(n.std))
    checkpoint = folder / "tiny.pt"
    torch.save({"model": model.state_dict(), "model_config": model.config.to_json(), "step": 1, "log": []}, checkpoint)
    train = folder / "train.h5"
    build(BuildConfig(kind="train", train_triangles=400, motions_per_kind=1, garment_types=("tshirt",), max_frames=2),
          train)
    return checkpoint, train, folder


def study_json(path, project, makehuman):
    rows = [{"set": s, "level": lv, "method": "gnn (formula K=9)", "relative_gap": g}
            for s, gaps in (("project", project), ("makehuman", makehuman)) for lv, g in zip((1, 2, 3, 4), gaps)]
    rows.append({"set": "project", "level": 1, "method": "newton converged", "relative_gap": 0.0})
    path.write_text(json.dumps({"rows": rows, "meta": {"weights": "a test study"}}))
    return path


def results_json(path, full_lv4):
    rows = [{"level": lv, "variant": v, "garments": "project", "total_loss": loss, "nonfinite": 0}
            for lv in (3, 4) for v, loss in (("full", 1.0 if lv == 3 else full_lv4), ("no_propagation_control", 2.0),
                                             ("no_update_scaling", 3.0), ("mgn", 4.0))]
    path.write_text(json.dumps(rows))
    return path


@pytest.fixture(scope="module")
def measured(gates, tiny, sim_binary):
    checkpoint, train, folder = tiny
    out, md = folder / "gates.json", folder / "GATES.md"
    argv = ["--weights", str(checkpoint), "--json", str(out), "--md", str(md), "--threads", "1",
            "--only", ",".join(FAST + ("accuracy", "ablations")), "--binary", str(sim_binary),
            "--train-data", str(train), "--work", str(folder / "work"),
            "--study-json", str(study_json(folder / "study.json", [0.05, 0.06, 0.07, 0.08], [0.1, 0.2, 0.3, 0.6])),
            "--results-json", str(results_json(folder / "results.json", full_lv4=1.5))]
    assert gates.main(argv) == 0
    return json.loads(out.read_text()), md.read_text()


def test_every_gate_has_a_target_a_value_and_a_pass_that_follows(gates, measured):
    result, _ = measured
    by_name = {g["name"]: g for g in result["gates"]}
    assert list(by_name) == [g.name for g in gates.GATES]     # every gate, in order, once
    for name, g in by_name.items():
        assert g["target"] == gates.BY_NAME[name].target and g["target"]
        if g["measured"] == gates.NOT_MEASURED:
            assert g["pass"] is None and g["note"], name     # never a pass, and says why
            assert g["value"] == gates.NOT_MEASURED
        else:
            assert isinstance(g["measured"], dict)
            expected = all(gates.check_holds(g["measured"][part], op, bound) for part, op, bound in g["checks"])
            expected = expected or bool(name == "speed" and g["measured"].get("trade"))   # see test_speed_trade
            assert g["pass"] is expected, name
    for name in FAST + ("accuracy", "ablations"):
        assert by_name[name]["measured"] != gates.NOT_MEASURED, name
    for name in ("drape_drop", "drape_shape", "demo_levels", "stability", "speed"):
        assert by_name[name]["pass"] is None
    assert result["passed"] + result["failed"] + result["not_measured"] == len(gates.GATES)
    assert result["passed"] == sum(g["pass"] is True for g in result["gates"])


def test_the_single_frame_gaps_are_gaps_against_the_optimum(measured):
    result, _ = measured
    by_name = {g["name"]: g for g in result["gates"]}
    assert result["lv0"].startswith("tshirt/lv0 of ")
    for name, bound in (("free_fall_gap", 0.01), ("falling_gap", 0.01), ("stretch_gap", 0.3)):
        m = by_name[name]["measured"]
        assert m["newton_converged"], name
        assert m["E_star"] < m["E_zero"], name                       # the frame has room to improve
        assert m["E"] >= m["E_star"] - 1e-9 * max(1.0, abs(m["E_star"])), name   # nothing beats the optimum
        assert m["gap"] == pytest.approx((m["E"] - m["E_star"]) / (m["E_zero"] - m["E_star"]), rel=1e-9)
        assert by_name[name]["pass"] is (m["gap"] <= bound)
    # a random tiny model is nowhere near the optimum of a free fall
    assert by_name["free_fall_gap"]["pass"] is False


def test_the_free_fall_of_the_shirt(measured):
    result, _ = measured
    by_name = {g["name"]: g for g in result["gates"]}
    m = by_name["shirt_fall_distance"]["measured"]
    assert m["exact_m"] == pytest.approx(30 * 31 / 2 * 9.81 / 900)      # 5.07 m
    assert m["error"] == pytest.approx(abs(m["fallen_m"] - m["exact_m"]) / m["exact_m"])
    assert by_name["shirt_fall_distance"]["pass"] is (m["error"] <= 0.02)
    s = by_name["shirt_fall_stretch"]["measured"]
    assert 0 < s["p99"] <= s["max"] and np.isfinite(s["max"])
    assert "build/bin/pb4u_sim --garment assets/shirt.obj --frames 30" in by_name["shirt_fall_stretch"]["commands"][0]


def test_the_read_gates_follow_their_files(gates, measured, tiny):
    result, _ = measured
    by_name = {g["name"]: g for g in result["gates"]}
    acc = by_name["accuracy"]
    assert acc["measured"]["project"] == pytest.approx(0.08) and acc["measured"]["makehuman"] == pytest.approx(0.6)
    assert acc["pass"] is False                                        # MakeHuman Lv4 0.6 > 0.5
    abl = by_name["ablations"]
    assert abl["measured"]["compared"] == 6 and abl["measured"]["lost"] == 0 and abl["pass"] is True
    # the same files, changed to the other side of their bounds
    _, _, folder = tiny
    args = type("Args", (), {"study_json": str(study_json(folder / "s2.json", [0.05] * 4, [0.4] * 4)),
                             "results_json": str(results_json(folder / "r2.json", full_lv4=2.5))})()
    m = gates.Measure("unused.h5", None, None, args)
    assert gates.judge("accuracy", gates.jsonable(m.accuracy())) is True
    lost = m.ablations()
    assert lost["lost"] == 1 and gates.judge("ablations", lost) is False   # Lv4: no_propagation_control 2.0 < 2.5
    partial = study_json(folder / "s3.json", [0.05] * 4, [0.4] * 4)
    rows = json.loads(partial.read_text())
    rows["rows"] = [r for r in rows["rows"] if r["set"] != "makehuman"]
    partial.write_text(json.dumps(rows))
    args.study_json = str(partial)
    value, why = m.accuracy()
    assert value == gates.NOT_MEASURED and "makehuman" in why


def test_speed_trade(gates):
    """Past its targets the speed gate passes only by a measured trade: the same run timed the network
    alone, and passes gates that a gate file of the same weights with --refine 0 fails."""
    def run(lv1, lv4, network=True, demo=True):
        m = {"lv1_ms": lv1, "lv4_ms": lv4}
        if network:
            m.update(lv1_network_ms=30.0, lv4_network_ms=110.0)
        speed = {"name": "speed", "measured": m, "pass": gates.judge("speed", m)}
        return [{"name": "demo_levels", "pass": demo}, {"name": "drape_drop", "pass": True}, speed], speed
    alone = {"refine": 0, "sha256": "abc", "date": "d",
             "gates": [{"name": "demo_levels", "pass": False}, {"name": "drape_drop", "pass": True}]}
    entries, speed = run(115.0, 392.0)
    assert speed["pass"] is False
    assert gates.speed_trade(entries, alone, "alone.json", "abc") is None
    assert speed["pass"] is True and speed["measured"]["trade"]["gained"] == ["demo_levels"]
    assert speed["measured"]["trade"]["extra_ms"] == pytest.approx([85.0, 282.0])
    assert gates.verdict(True, speed) == "pass (a measured trade)" and "+85.0 / +282.0 ms" in speed["value"]
    # no trade: within the targets, no timing of the network alone, no file, another file, nothing gained
    entries, speed = run(25.0, 140.0)
    assert speed["pass"] is True and gates.speed_trade(entries, alone, "a", "abc") and "trade" not in speed["measured"]
    for kwargs, file, sha in (({"network": False}, alone, "abc"), ({}, None, "abc"), ({}, alone, "other"),
                              ({}, dict(alone, refine=20), "abc"), ({"demo": False}, alone, "abc")):
        entries, speed = run(115.0, 392.0, **kwargs)
        assert gates.speed_trade(entries, file, "a", sha) and speed["pass"] is False, kwargs
        assert gates.verdict(False, speed) == "FAIL"


def test_judging_a_measurement(gates):
    assert gates.judge("drape_shape", gates.NOT_MEASURED) is None
    assert gates.judge("drape_shape", {"p99": 1.1, "max": 1.2, "inside": 0.005}) is True
    assert gates.judge("drape_shape", {"p99": 1.1, "max": 1.2, "inside": 0.02}) is False
    assert gates.judge("drape_shape", {"p99": 1.1, "max": 1.2}) is False          # a part not measured fails
    assert gates.judge("free_fall_gap", {"gap": "inf"}) is False
    assert gates.judge("free_fall_gap", {"gap": "nan"}) is False
    assert gates.judge("stability", {"passed": 20}) is True
    # the drape holds its height: a shirt flung upwards fails as one that slid down does
    assert gates.judge("drape_drop", {"drop_m": 0.02, "moved_m": 0.02}) is True
    assert gates.judge("drape_drop", {"drop_m": -154.0, "moved_m": 154.0}) is False
    assert gates.judge("stability", {"passed": 19}) is False
    assert gates.judge("demo_levels", {"stopped": 1, "p99": 1.0}) is False
    assert gates.judge("demo_levels", {"stopped": 0, "p99": None}) is False
    assert gates.jsonable({"a": float("inf"), "b": np.float32(2.0)}) == {"a": "inf", "b": 2.0}


def test_the_document_names_the_weights_and_every_gate(gates, measured, tiny):
    result, md = measured
    checkpoint, _, _ = tiny
    import hashlib
    assert result["sha256"] == hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert result["sha256"] in md and result["machine"]["cpu"] in md
    for g in gates.GATES:
        assert f"| {g.name} |" in md
    assert "## Not measured" in md and "not selected (--only)" in md


def test_compare_counts_the_passes(gates, measured, tiny, capsys):
    result, _ = measured
    _, _, folder = tiny
    old = json.loads(json.dumps(result))
    for g in old["gates"]:
        if g["pass"] is True:
            g["pass"] = False
    (folder / "old.json").write_text(json.dumps(old))
    new_passes = sum(g["pass"] is True for g in result["gates"])
    assert gates.main(["--json", str(folder / "gates.json"), "--compare", str(folder / "old.json")]) == 0
    text = capsys.readouterr().out
    assert f"old passes 0 of {len(gates.GATES)} gates, new passes {new_passes}" in text
    assert ("may replace" in text) is (new_passes > 0)
    assert gates.main(["--json", str(folder / "old.json"), "--compare", str(folder / "gates.json")]) == 0
    assert "may not replace" in capsys.readouterr().out


def test_unknown_gates_are_refused(gates, tiny):
    checkpoint, _, folder = tiny
    with pytest.raises(SystemExit):
        gates.main(["--weights", str(checkpoint), "--json", str(folder / "x.json"), "--only", "no_such_gate"])
    assert not (folder / "x.json").exists()


def test_stretch_and_fall_measures(gates):
    from test_mesh import grid
    v, f = grid(6, 0.3)
    v, f = np.asarray(v, np.float32), np.asarray(f, np.int32)
    stretch = gates.edge_stretch(v, f)
    assert np.allclose(stretch(v), 1.0)
    moved = np.stack([v + [0.0, -1.0, 0.0], 1.1 * v])                  # a rigid drop, then a 10% scale
    s = stretch(moved)
    assert s.shape[0] == 2 and np.allclose(s[0], 1.0) and np.allclose(s[1], 1.1)
    assert gates.discrete_fall(1) == pytest.approx(9.81 / 900)
    assert gates.discrete_fall(30) == pytest.approx(5.0685)


def test_render_rewrites_the_document_from_the_json(gates, measured, tiny):
    result, md = measured
    _, _, folder = tiny
    out = folder / "again.md"
    assert gates.main(["--json", str(folder / "gates.json"), "--md", str(out), "--render"]) == 0
    assert out.read_text() == md == gates.document(result)


def test_the_stability_gate_reads_the_suites_rows_of_these_weights(gates, tmp_path, sim_binary, monkeypatch):
    """--stability-json: the gate counts tools/stability.py's rows of the measured method on these
    very weights (their SHA-256), and is not measured while a case of the suite has no such row."""
    from types import SimpleNamespace

    from pb4u import stability as suite
    from pb4u._paths import asset_path
    weights = asset_path("pb4u_default.h5")
    names = [f"case_{i}" for i in range(22)]
    monkeypatch.setattr(suite, "build_cases", lambda work, quick, only=None: [SimpleNamespace(name=n) for n in names])
    digest = suite.weights_digest(None)
    assert digest == suite.weights_digest(weights) == gates.sha256(weights)
    rows = [{"case": n, "solver": "gnn+vbd:20", "status": "pass" if i < 20 else "detected", "frames": 10,
             "frames_done": 10, "message": "", "weights_sha256": digest} for i, n in enumerate(names)]
    rows.append({"case": "case_0", "solver": "gnn", "status": "fail", "weights_sha256": digest})    # another method
    rows.append({"case": "case_1", "solver": "gnn+vbd:20", "status": "fail", "weights_sha256": "0" * 64})
    rows = rows[1:] + rows[:1]   # order does not matter

    def gate(rows):
        path = tmp_path / "stability.json"
        path.write_text(json.dumps({"meta": {}, "rows": rows}))
        out = tmp_path / "g.json"
        assert gates.main(["--weights", str(weights), "--json", str(out), "--md", str(tmp_path / "G.md"), "--only",
                           "stability", "--stability-json", str(path), "--binary", str(sim_binary),
                           "--work", str(tmp_path / "work")]) == 0
        return next(g for g in json.loads(out.read_text())["gates"] if g["name"] == "stability")

    g = gate(rows)
    assert g["measured"]["passed"] == 20 and g["measured"]["detected"] == 2 and g["pass"] is True
    assert "read from" in g["commands"][0]
    g = gate([r for r in rows if not (r["case"] == "case_5" and r["solver"] == "gnn+vbd:20")])
    assert g["measured"] == gates.NOT_MEASURED and g["pass"] is None and "case_5" in g["note"]
