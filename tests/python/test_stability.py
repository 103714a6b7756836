"""Stability: the divergence guard of the engine and of the torch reference stop at the same frame,
vertex and measure; pb4u_sim stops a diverging run with one line and writes nothing; and the fast
cases of the stability suite (pb4u.stability, tools/stability.py: degenerate garments, a tiny garment, pins only,
a body with holes or flipped normals) each pass or are detected, never fail."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
import torch

import pb4u_cpp
from pb4u._paths import asset_path
from pb4u.graph import GarmentGraph
from pb4u.simulate import (DivergenceError, DivergenceGuard, DivergenceLimits, SceneState, check_step, guard_edges,
                           rollout)
from pb4u.weights import load_weights


@pytest.fixture(scope="module")
def shirt():
    mesh = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    return np.ascontiguousarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)


def first_divergence_torch(model, scene, frames, limits):
    try:
        rollout(model, scene, frames, losses=None, limits=limits)
    except DivergenceError as e:
        return e.frame, e.reason, e.vertex, e.value, e.steps
    return None


def first_divergence_cpp(weights, rest, faces, frames, limits, body):
    sim = pb4u_cpp.Simulator(weights, rest, faces, max_stretch=limits.max_stretch, max_speed=limits.max_speed,
                             drift_stretch=limits.drift_stretch, drift_frames=limits.drift_frames, refine=0)
    try:
        sim.rollout(rest, frames, body_frames=None if body is None else body[0][None], body_faces=None if body is None else body[1])
    except pb4u_cpp.DivergenceError as e:
        assert isinstance(e, pb4u_cpp.Error)
        return e.frame, e.reason, e.vertex, e.value, e.steps
    return None


@pytest.mark.parametrize("with_body", [False, True], ids=["free", "body"])
@pytest.mark.parametrize("max_stretch", [1.5, 3.0])
def test_engine_and_torch_stop_at_the_same_step(shirt, body, with_body, max_stretch):
    """The shipped model, which drifts within tens of frames on this shirt, is stopped by both
    guards at the same frame and vertex with the same stretch (to float rounding)."""
    torch.set_num_threads(2)
    pb4u_cpp.set_num_threads(2)
    model, _ = load_weights(asset_path("pb4u_default.h5"))
    model.eval()
    rest, faces = shirt
    limits = DivergenceLimits(max_stretch=max_stretch, drift_frames=0)
    scene = SceneState(GarmentGraph.build(rest, faces), body[0][None] if with_body else None,
                       body[1] if with_body else None)
    expected = first_divergence_torch(model, scene, 80, limits)
    got = first_divergence_cpp(str(asset_path("pb4u_default.h5")), rest, faces, 80, limits, body if with_body else None)
    assert expected is not None, "the shipped model no longer drifts here: pick a harder scene for this test"
    assert got is not None
    assert got[:3] == expected[:3]
    assert got[3] == pytest.approx(expected[3], rel=1e-3)
    assert got[3] > max_stretch


def test_engine_and_torch_stop_a_slow_drift_at_the_same_step(shirt):
    """The drift guard (the largest stretch past drift_stretch for drift_frames steps in a row) stops
    both engines at the same frame, where the rollout without a guard first stays stretched that long."""
    torch.set_num_threads(2)
    pb4u_cpp.set_num_threads(2)
    model, _ = load_weights(asset_path("pb4u_default.h5"))
    model.eval()
    rest, faces = shirt
    scene = SceneState(GarmentGraph.build(rest, faces), None, None)
    stretch = rollout(model, scene, 40, losses=None, limits=None)["positions"]
    edges, length = guard_edges(scene.graph)
    per_frame = ((stretch[1:, edges[:, 1]] - stretch[1:, edges[:, 0]]).norm(dim=-1) / length).max(dim=1).values
    # a drift limit the run crosses well before any single-step limit would trip
    drift = float(per_frame[5]) * 0.9
    limits = DivergenceLimits(max_stretch=0, max_speed=0, drift_stretch=drift, drift_frames=4)
    expected = first_divergence_torch(model, scene, 40, limits)
    got = first_divergence_cpp(str(asset_path("pb4u_default.h5")), rest, faces, 40, limits, None)
    assert expected is not None and expected[1] == "drift" and expected[4] == 4
    above = (per_frame > drift).numpy()
    first = next(t for t in range(len(above) - 3) if above[t:t + 4].all())
    assert expected[0] == first + 4   # frames are 1-based: the 4th stretched frame in a row
    assert got is not None and got[1] == "drift"
    assert got[0] == expected[0] and got[2] == expected[2] and got[4] == expected[4]
    assert got[3] == pytest.approx(expected[3], rel=1e-3)


def test_torch_guard_measures_like_the_engine(shirt):
    rest, faces = shirt
    graph = GarmentGraph.build(rest, faces)
    guard = guard_edges(graph)
    x = torch.tensor(rest)
    health = check_step(x, x, guard, 1 / 30, DivergenceLimits())
    assert health["max_stretch"] == pytest.approx(1.0) and health["max_speed"] == 0.0
    moved = x.clone()
    moved[5] += torch.tensor([0.0, 3.0, 0.0])   # 3 m in a frame: 90 m/s
    with pytest.raises(DivergenceError, match="stretched to"):   # the stretch is checked before the speed
        check_step(moved, x, guard, 1 / 30, DivergenceLimits())
    with pytest.raises(DivergenceError, match=r"vertex 5 moved at 90 m/s \(limit 50 m/s\)"):
        check_step(moved, x, guard, 1 / 30, DivergenceLimits(max_stretch=0))
    moved[9, 2] = float("nan")
    with pytest.raises(DivergenceError, match="vertex 9 became infinite or NaN"):
        check_step(moved, x, guard, 1 / 30, DivergenceLimits(0, 0))
    for bad in (DivergenceLimits(drift_stretch=0.5), DivergenceLimits(drift_frames=-1)):
        with pytest.raises(ValueError):
            DivergenceGuard(graph, bad)
        with pytest.raises(pb4u_cpp.Error):
            pb4u_cpp.Simulator(str(asset_path("pb4u_default.h5")), rest, faces, drift_stretch=bad.drift_stretch,
                               drift_frames=bad.drift_frames)
    sim = pb4u_cpp.Simulator(str(asset_path("pb4u_default.h5")), rest, faces, refine=0)   # the network's guard
    sim.step(rest, rest)
    assert set(sim.health) == {"max_stretch", "max_speed"}
    assert sim.drift_streak == 0   # one step from rest stays under 1.5
    tight = pb4u_cpp.Simulator(str(asset_path("pb4u_default.h5")), rest, faces, drift_stretch=1.0, drift_frames=5,
                             refine=0)
    tight.step(rest, rest)
    assert tight.health["max_stretch"] > 1.0 and tight.drift_streak == 1
    tight.reset_guard()
    assert tight.drift_streak == 0


def test_cli_stops_a_diverging_run_with_one_line_and_no_output(sim_binary, shirt, tmp_path):
    # the network alone (--refine 0), whose free fall stretches the shirt within a few frames
    out, stats = tmp_path / "run.h5", tmp_path / "stats.json"
    p = subprocess.run([str(sim_binary), "--garment", str(asset_path("shirt.obj")), "--frames", "30", "--quiet", "--refine", "0",
                        "--max-stretch", "1.05", "--out", str(out), "--stats-json", str(stats)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 1
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "diverged at frame" in lines[0] and "--max-stretch" in lines[0], p.stderr
    assert not out.exists() and not stats.exists() and not list(tmp_path.iterdir())
    # with the guard off the same run finishes (finite positions are all it then asks for)
    p = subprocess.run([str(sim_binary), "--garment", str(asset_path("shirt.obj")), "--frames", "8", "--quiet", "--refine", "0",
                        "--max-stretch", "0", "--max-speed", "0", "--drift-frames", "0", "--stats-json", str(stats)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    per_frame = json.loads(stats.read_text())["per_frame"]
    assert len(per_frame["stretch"]) == 8 and max(per_frame["stretch"]) > 1.05
    # the drift guard alone: stretched past 1.05 for 3 frames in a row
    p = subprocess.run([str(sim_binary), "--garment", str(asset_path("shirt.obj")), "--frames", "30", "--quiet",
                        "--refine", "0", "--max-stretch", "0", "--max-speed", "0", "--drift-stretch", "1.05", "--drift-frames", "3",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and "for 3 frames in a row" in p.stderr and "--drift-stretch" in p.stderr, p.stderr
    assert not out.exists()


FAST_CASES = ["tiny_garment", "zero_area", "duplicate_vertices", "sliver", "non_manifold", "isolated_vertices",
              "pins_only", "body_with_holes", "body_flipped"]


@pytest.fixture(scope="module")
def suite(root):
    import pb4u.stability
    return pb4u.stability


def test_fast_stability_cases_pass_or_are_detected(suite, sim_binary, tmp_path):
    cases = {c.name: c for c in suite.build_cases(tmp_path, quick=True, only=FAST_CASES)}
    assert set(cases) == set(FAST_CASES)
    rows = []
    for name in FAST_CASES:
        case = cases[name]
        case.frames = 40
        rows.append(suite.run_case(sim_binary, case, "gnn", None, tmp_path, 2, 300))
    rows.append(suite.run_case(sim_binary, cases["non_manifold"], "newton", None, tmp_path, 2, 300))
    extra = suite.run_case(sim_binary, cases["tiny_garment"], "vbd:1+x1.000001/10", None, tmp_path, 2, 300)
    assert extra["extra_sweep_solves"] >= 1 and "extra_sweep_solves" not in rows[-1]
    assert extra["weights_sha256"] == suite.weights_digest(None) and len(extra["weights_sha256"]) == 64
    rows.append(extra)
    for r in rows:
        assert r["status"] in ("pass", "detected"), r
        if r["status"] == "detected":
            assert "diverged at frame" in r["message"]
    # the judge itself: a finished run outside the bounds is a failure
    ok, _ = suite.judge({"frames": 40, "per_frame": {"energy_total": [0.0] * 40, "stretch": [1.0] * 39 + [2.0],
                                                     "penetration": [0.0] * 40}})
    assert not ok
    ok, _ = suite.judge({"frames": 40, "per_frame": {"energy_total": [0.01] * 40, "stretch": [1.1] * 40,
                                                     "penetration": [0.01] * 40}})
    assert ok


def test_solver_specs_give_flags_and_frames(suite):
    args, capped = suite.solver_args("newton")
    assert args == ["--solver", "newton", "--newton-iters", "20"] and capped
    assert suite.frames_for("newton", 200) == suite.NEWTON_FRAMES
    assert suite.frames_for("gnn+vbd:20", 200) == 200
    # /F: Newton or block descent alone over the first F frames of the case (at most all of them)
    assert suite.solver_args("newton/200") == suite.solver_args("newton")
    assert suite.frames_for("newton/200", 200) == 200 and suite.frames_for("newton/500", 200) == 200
    assert suite.frames_for("vbd:20@10/150!", 200) == 150
    args, _ = suite.solver_args("vbd:20@10/150!")
    assert args[:4] == ["--solver", "vbd", "--vbd-iters", "20"] and "--substeps" in args and args[-2:] == ["--step-filter", "off"]
    args, _ = suite.solver_args("gnn+vbd:20+x1.4@2")
    assert args[:2] == ["--extra-sweeps-above", "1.4"] and "--refine" in args and "--substeps" in args
    assert suite.frames_for("gnn+vbd:20+x1.4", 200) == 200
    for bad in ("newton/0", "newton/x", "gnn/100", "gnn+vbd:20/100", "solver", "gnn+vbd:20+x0.9", "newton+x1.4",
                "vbd:20+xhigh"):
        with pytest.raises(ValueError):
            suite.solver_args(bad)


def test_two_piece_case_pins_the_skirt_waistband_to_the_body(suite, tmp_path):
    # unpinned, the skirt slides off the hips and falls freely: the case would test no solver
    (case,) = suite.build_cases(tmp_path, quick=True, only=["separate_pieces"])
    shirt = len(pb4u_cpp.load_mesh(str(asset_path("shirt.obj"))).vertices)
    spec = case.args[case.args.index("--pin") + 1]
    assert spec.startswith("indices=") and spec.endswith("@body")
    pinned = np.array([int(i) for i in spec[len("indices="):-len("@body")].split(",")])
    pieces = np.asarray(pb4u_cpp.load_mesh(str(case.garment)).vertices)
    assert pinned.min() >= shirt, "only skirt vertices are pinned"
    skirt_y = pieces[shirt:, 1]
    assert np.allclose(pieces[pinned, 1], skirt_y.max(), atol=1e-4), "the pins are the skirt's top loop"
    assert len(pinned) >= 20


def test_fast_arm_case_swings_the_skinned_body_whole_at_10_m_s(suite, tmp_path):
    # the arm moves through the body's skeleton, so the body stays whole (a rigid shift of the
    # arm's vertices tore it at the shoulder, 17.5x), and its fastest vertex reaches 10 m/s
    (case,) = suite.build_cases(tmp_path, quick=True, only=["limb_10_m_s"])
    frames, _, sample_rate = pb4u_cpp.read_pc2(str(case.args[case.args.index("--body-motion") + 1]))
    frames = np.asarray(frames, np.float64)
    assert sample_rate == pytest.approx(1.0 / suite.LIMB_SAMPLES)
    body = pb4u_cpp.load_mesh(str(case.body))
    assert frames.shape[1:] == (len(body.vertices), 3), "the cache follows the body's own vertex order"
    dt = 1.0 / (30.0 * suite.LIMB_SAMPLES)
    speed = np.linalg.norm(np.diff(frames, axis=0), axis=2).max() / dt
    assert 9.5 <= speed <= 10.5
    f = np.asarray(body.faces)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    rest = np.linalg.norm(frames[0, edges[:, 0]] - frames[0, edges[:, 1]], axis=1)
    worst = max((np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1) / rest).max() for p in frames[::5])
    assert worst < 4.0, f"a body edge stretched {worst:.2f}x: the body tears"
