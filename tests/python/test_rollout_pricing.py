"""tools/rollout_pricing.py: method specs map to pb4u_sim's flags, a rollout is priced frame by
frame against the reference, runs are reused while their command is the same, and the document
lists every method (a failed one as failed)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import load_tool


@pytest.fixture(scope="module")
def pricing():
    return load_tool("rollout_pricing")


def test_method_specs(pricing):
    assert pricing.method_args("gnn") == ["--refine", "0"]
    assert pricing.method_args("gnn+vbd:20") == ["--refine", "20"]
    assert pricing.method_args("vbd:50") == ["--solver", "vbd", "--vbd-iters", "50"]
    assert pricing.method_args("newton:2") == ["--solver", "newton", "--newton-iters", "2"]
    assert pricing.method_args(pricing.REFERENCE)[-1] == str(pricing.REFERENCE_CAP)
    assert "shipped default" in pricing.label("gnn+vbd:20")
    assert pricing.label("newton:1") == "Newton, at most 1 iteration"
    for bad in ("gnn:3", "vbd", "vbd:many", "newton:", "pbd:10"):
        with pytest.raises(SystemExit, match="unknown method"):
            pricing.method_args(bad)


def test_a_rollout_is_priced_against_the_reference(pricing):
    from pb4u.gates.measure import edge_stretch
    rest = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
    frames = np.repeat(rest[None], 5, axis=0)
    reference = frames.astype(np.float64)
    moved = frames.copy()
    moved[1:, :, 1] += np.float32(0.001) * np.arange(1, 5, dtype=np.float32)[:, None]   # 1, 2, 3, 4 mm off
    moved[2, 3, 0] += np.float32(0.5)   # one frame with a stretched edge
    result = {"spec": "vbd:20", "command": "pb4u_sim ...", "positions": moved,
              "penetration": np.array([0.0, 0.01, 0.0, 0.0]), "stats": {"ms_per_frame": {"median": 12.5}}}
    row = pricing.price(result, reference, edge_stretch(rest, faces))
    assert row["frames"] == 4 and row["ms_per_frame"] == 12.5
    assert row["last_mm"] == pytest.approx(4.0, rel=1e-4)
    assert row["max_mm"] == pytest.approx((2.0 * 3 + np.hypot(2.0, 500.0)) / 4, rel=1e-4)
    assert row["p99_stretch_max"] > 1.3 and row["inside_max"] == 0.01
    same = pricing.price(dict(result, positions=frames), reference, edge_stretch(rest, faces))
    assert same["mean_mm"] == 0.0 and same["p99_stretch_max"] == pytest.approx(1.0)


def test_the_document_lists_every_method(pricing):
    ref = {"spec": pricing.REFERENCE, "label": "Newton", "command": "pb4u_sim ref", "ms_per_frame": 5000.0,
           "p99_stretch_max": 1.2, "newton_iterations": {"median": 20, "max": 60, "unconverged_frames": 0}}
    rows = [{"spec": "vbd:20", "label": pricing.label("vbd:20"), "command": "pb4u_sim vbd", "ms_per_frame": 250.0,
             "mean_mm": 3.25, "max_mm": 9.0, "last_mm": 7.5, "p99_stretch_max": 1.25, "inside_max": 0.002},
            {"spec": "gnn", "command": "pb4u_sim gnn", "error": "pb4u_sim: error: diverged"}]
    meta = {"date": "2026-12-21", "machine": "x", "command": "tools/rollout_pricing.py", "threads": 2, "level": 1,
            "vertices": 4, "frames": 4}
    text = pricing.render({"meta": meta, "reference": ref, "rows": rows})
    assert "| block descent alone, 20 sweeps | 250 | 20.0 | 3.2 / 9.0 / 7.5 | 1.250 | 0.20% |" in text
    assert "| network alone (--refine 0) | failed: pb4u_sim: error: diverged |" in text
    assert "every frame converged" in text and "    pb4u_sim ref" in text


def test_runs_are_kept_and_reused(pricing, sim_binary, small_garment, tmp_path):
    first = pricing.run(sim_binary, small_garment, "vbd:2", 2, 1, tmp_path)
    assert "error" not in first and first["positions"].shape[0] == 3
    kept = tmp_path / "vbd_2.h5"
    stamp = kept.stat().st_mtime_ns
    again = pricing.run(sim_binary, small_garment, "vbd:2", 2, 1, tmp_path)
    assert kept.stat().st_mtime_ns == stamp and np.array_equal(again["positions"], first["positions"])
    longer = pricing.run(sim_binary, small_garment, "vbd:2", 3, 1, tmp_path)   # another command: run again
    assert longer["positions"].shape[0] == 4
