"""The machinery of pb4u.study (tools/accuracy_vs_time.py) on a small scene: a sheet falling onto a floor. The
study's claims rest on it: converged Newton is the lowest energy of the frame (E*), capped Newton
lies between E* and the inertial prediction E₀, every method is priced by the same function."""
from __future__ import annotations


import numpy as np
import pytest

import pb4u_cpp
from pb4u._paths import asset_path

from test_mesh import grid


@pytest.fixture(scope="module")
def study(root):
    import pb4u.study
    return pb4u.study


@pytest.fixture(scope="module")
def scene(study):
    v, f = grid(12, 0.4)
    v = np.ascontiguousarray(v + [0.0, 0.004, 0.0], np.float32)   # horizontal, 4 mm above the floor
    floor = np.array([[-2, 0, -2], [2, 0, -2], [2, 0, 2], [-2, 0, 2]], np.float32)
    floor_faces = np.array([[0, 2, 1], [0, 3, 2]], np.int32)
    prev = v + np.float32([0.0, 0.01, 0.0])   # falling at 0.3 m/s
    frame = study.Frame(v, prev, floor, floor, floor_faces)
    return v, f, frame


def test_converged_newton_is_the_optimum_and_capped_newton_lies_between(study, scene):
    v, f, frame = scene
    dt = 1.0 / 30.0
    energy = pb4u_cpp.Energy(v, f)
    solver = pb4u_cpp.Newton(v, f)
    x_star, _, report = study.newton_step(solver, frame, dt, study.CONVERGED)
    assert report["converged"]
    e_star = study.energy(energy, frame, x_star, dt, study.TRAINING)
    e_zero = study.energy(energy, frame, frame.x_t + frame.v_t, dt, study.TRAINING)
    assert e_star < e_zero
    gaps = []
    for n in (1, 2, 5):
        x, ms, _ = study.newton_step(solver, frame, dt, n)
        assert ms > 0
        e = study.energy(energy, frame, x, dt, study.TRAINING)
        gaps.append((e - e_star) / (e_zero - e_star))
    assert all(-1e-6 <= g <= 1.0 for g in gaps)
    assert gaps[-1] <= gaps[0]
    # the shipped network's result, priced by the same function, is no lower than the optimum
    gnn = study.GnnMethod("gnn", str(asset_path("pb4u_default.h5")), v, f)
    x, ms = gnn.step(frame, dt)
    assert x.shape == v.shape and ms > 0
    assert study.energy(energy, frame, x, dt, study.TRAINING) >= e_star - 1e-9
    # contacts at t+1 are found at the priced positions: sinking the sheet into the floor costs
    below = x_star - np.float32([0.0, 0.01, 0.0])
    assert study.energy(energy, frame, below, dt, study.TRAINING) > e_star + 1.0
    assert study.energy(energy, frame, np.full_like(x_star, np.nan), dt, study.TRAINING) == float("inf")


def test_pareto_front_keeps_the_points_nothing_beats(study):
    points = [(10.0, 0.5, "a"), (5.0, 0.9, "b"), (20.0, 0.6, "c"), (30.0, 0.1, "d"), (5.0, 0.95, "e")]
    assert [p[2] for p in study.pareto(points)] == ["b", "a", "d"]


def test_newton_options_change_the_path_not_the_optimum(study, scene):
    """exact_below and requery_iterations steer the iterates (the exact Hessian from the start;
    contacts held from the first iterate), not the frame's minimum."""
    v, f, frame = scene
    dt = 1.0 / 30.0
    energy = pb4u_cpp.Energy(v, f)
    solver = pb4u_cpp.Newton(v, f)
    common = dict(dt=dt, acceleration=study.GRAVITY, friction=study.FRICTION, body_next=frame.query_next,
                  contact_t=frame.contact_t, max_iterations=study.CONVERGED, contact_radius=study.RADIUS,
                  tolerance=1e-4, **study.TRAINING)
    x_ref, ref = solver.step(frame.x_t, frame.v_t, **common)
    x_exact, exact = solver.step(frame.x_t, frame.v_t, exact_below=float("inf"), **common)
    assert ref["converged"] and exact["converged"]
    assert ref["gradient_history"] != exact["gradient_history"]
    e_ref = study.energy(energy, frame, x_ref, dt, study.TRAINING)
    assert study.energy(energy, frame, x_exact, dt, study.TRAINING) == pytest.approx(e_ref, rel=1e-6, abs=1e-9)
    held = solver.step(frame.x_t, frame.v_t, requery_iterations=0, **common)[1]
    assert held["converged"] and held["energy"] >= ref["energy"] - 1e-9
    with pytest.raises(TypeError):
        solver.step(frame.x_t, frame.v_t, exact_below="often", **common)


def test_an_interrupted_study_resumes_only_with_the_same_settings(study, tmp_path):
    partial = tmp_path / "partial.json"
    key = {"weights": "abc", "levels": [1, 2], "warmup": 2, "frames": 2}
    assert study.resume_point(partial, key, True) == ([], [], [])           # nothing saved yet
    study.write_json({"key": key, "rows": [{"method": "gnn"}], "checks": [{"newton_above": 0}],
                      "done": [["project", 1]]}, partial)
    assert study.resume_point(partial, key, True) == ([{"method": "gnn"}], [{"newton_above": 0}], [("project", 1)])
    assert study.resume_point(partial, key, False) == ([], [], [])          # --resume not given
    assert study.resume_point(partial, key | {"weights": "other"}, True) == ([], [], [])
    assert not (tmp_path / "partial.json.tmp").exists()


def test_block_descent_methods_approach_the_optimum(study, scene):
    """More sweeps close more of the gap; a refinement starts from the guess it is given and adds
    that guess's time to its own."""
    v, f, frame = scene
    dt = 1.0 / 30.0
    energy = pb4u_cpp.Energy(v, f)
    x_star, _, _ = study.newton_step(pb4u_cpp.Newton(v, f), frame, dt, study.CONVERGED)
    e_star = study.energy(energy, frame, x_star, dt, study.TRAINING)
    e_zero = study.energy(energy, frame, frame.x_t + frame.v_t, dt, study.TRAINING)
    gaps = []
    for n in (1, 5, 50):
        x, ms = study.BlockDescentMethod(f"vbd {n}", v, f, n).step(frame, dt)
        gaps.append(study.relative_gap(study.energy(energy, frame, x, dt, study.TRAINING), e_star, e_zero))
        assert ms > 0
    assert 1.0 > gaps[0] > gaps[1] > gaps[2] >= -1e-9
    assert gaps[2] < 0.05
    guess = (np.asarray(x_star), 123.0)   # from the optimum, refinement stays there
    x, ms = study.BlockDescentMethod("gnn+vbd 3", v, f, 3, gnn=object()).step(frame, dt, guess)
    assert ms >= 123.0
    e = study.energy(energy, frame, x, dt, study.TRAINING)
    assert study.relative_gap(e, e_star, e_zero) < 1e-3
    # a guess worse than coasting is not kept: the sweeps start from the inertial prediction, as
    # pb4u_sim's start search does, and end where block descent alone ends
    bad = (np.asarray(frame.x_t + frame.v_t, np.float32) + np.float32([0.05, 0.0, 0.05]), 7.0)   # slid sideways
    x_bad, _ = study.BlockDescentMethod("gnn+vbd 5", v, f, 5, gnn=object()).step(frame, dt, bad)
    x_alone, _ = study.BlockDescentMethod("vbd 5", v, f, 5).step(frame, dt)
    assert np.abs(np.asarray(x_bad) - np.asarray(x_alone)).max() < 1e-6


def test_the_fastest_method_to_each_gap(study):
    def row(method, ms, gap, sweeps=None, trained=True):
        r = {"set": "project", "level": 1, "method": method, "ms_per_frame": ms, "relative_gap": gap,
             "trained": trained}
        if sweeps is not None:
            r["sweeps"] = sweeps
        return r
    rows = [row("gnn (formula K=10)", 20.0, 0.5), row("gnn K=1", 5.0, 0.01, trained=False),
            row("vbd 1 sweeps", 10.0, 0.4, 1), row("vbd 10 sweeps", 100.0, 0.05, 10),
            row("gnn+vbd 1 sweeps", 30.0, 0.08, 1), row("gnn+vbd 10 sweeps", 120.0, 0.02, 10),
            row("newton 1 it", 400.0, 0.09), row("newton converged", 5000.0, 0.0),
            row("peer VBD (10 substeps x 10 it)", 1200.0, 0.2)]
    assert study.fastest(rows, 0.3)["method"] == "gnn+vbd 1 sweeps"   # the untrained K=1 does not count
    assert study.fastest(rows, 0.03)["method"] == "gnn+vbd 10 sweeps"
    assert study.fastest(rows, 0.1, "newton")["method"] == "newton 1 it"
    assert study.gap_at_time(rows, "vbd ", 30.0) == 0.4
    assert study.gap_at_time(rows, "vbd ", 5.0) is None
    text = "\n".join(study.fastest_section(rows, [1]))
    assert "| project | Lv1 | 0.1 | gnn+vbd 1 sweeps | 30.0 | 0.08 | 13.3 | ›40.0 |" in text
    assert "| project | Lv1 | 1 | 30.0, 0.08 | 0.4 | yes |" in text


def test_the_readme_table_of_methods(study):
    rows = [{"set": "project", "level": lv, "method": m, "ms_per_frame": ms, "relative_gap": gap, "trained": True}
            for lv, m, ms, gap in ((1, "gnn (formula K=27)", 26.0, 0.27), (4, "gnn (formula K=54)", 90.0, 0.2),
                                   (1, "gnn+vbd 2 sweeps", 49.2, 0.013), (4, "gnn+vbd 20 sweeps", 794.0, 0.004),
                                   (1, "newton converged", 2563.7, 0.0))]
    text = study.methods_table(rows)
    assert "| network alone (shipped weights, --refine 0) | 26 | 0.27 | 90 | 0.2 |" in text
    assert "| network + 20 sweeps (the shipped default) | – | – | 794 | 0.004 |" in text
    assert "| network + 2 sweeps | 49 | 0.013 | – | – |" in text
    assert "| newton converged | 2564 | 0 | – | – |" in text
    assert "vbd 10 sweeps" not in text   # no row without a measurement


def test_the_study_runs_the_sets_and_levels_asked_for(study):
    from types import SimpleNamespace as NS
    assert study.selection(NS(quick=False, sets="project", levels="4,1")) == (["project"], [1, 4])
    assert study.selection(NS(quick=True, sets="project", levels="4")) == (list(study.SETS), [1, 2])
    assert study.selection(NS(quick=False, sets=",".join(study.SETS), levels="1,2,3,4"))[1] == [1, 2, 3, 4]
    for sets, levels in (("shirts", "1"), ("project", "5"), ("project", "one"), ("", "1")):
        with pytest.raises(SystemExit, match="accuracy_vs_time"):
            study.selection(NS(quick=False, sets=sets, levels=levels))
