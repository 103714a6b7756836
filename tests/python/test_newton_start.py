"""pb4u_cpp.Newton from a given start point: the optimum is a fixed point, another start reaches the
same optimum, bad arguments raise ValueError with a sentence, and the report times each stage."""
from __future__ import annotations

import numpy as np
import pytest

import pb4u_cpp

N = 12            # quads per side of the sheet
SIZE = 0.5        # metres


@pytest.fixture(scope="module")
def sheet():
    """A sheet in the xz-plane pinned along its first row, falling: rest, faces, x_t, v_t, pins."""
    i, j = np.meshgrid(np.arange(N + 1), np.arange(N + 1), indexing="ij")
    rest = np.stack([SIZE * j / N, np.zeros_like(i, float), SIZE * i / N], -1).reshape(-1, 3).astype(np.float32)
    faces = []
    for a in range(N):
        for b in range(N):
            p = a * (N + 1) + b
            faces += [[p, p + N + 1, p + 1], [p + 1, p + N + 1, p + N + 2]]
    faces = np.asarray(faces, np.int32)
    pinned = np.zeros(len(rest), bool)
    pinned[: N + 1] = True
    v_t = np.zeros_like(rest)
    v_t[:, 1] = -0.006
    return rest, faces, rest.copy(), v_t, pinned


def _solve(solver, sheet, **kw):
    rest, _, x_t, v_t, pinned = sheet
    return solver.step(x_t, v_t, pinned=pinned, pin_targets=rest, friction=0.0, **kw)


def _bent(x, amplitude):
    """x displaced smoothly by up to `amplitude` metres, zero on the pinned row."""
    out = np.array(x, np.float64)
    w = out[:, 2] / SIZE
    out[:, 1] += amplitude * w * np.sin(3.0 * out[:, 0] / SIZE + 1.0)
    return out


def test_start_at_the_optimum_stays_there(sheet):
    solver = pb4u_cpp.Newton(sheet[0], sheet[1])
    optimum, first = _solve(solver, sheet, tolerance=1e-4, max_iterations=100)
    assert first["converged"]
    again, report = _solve(solver, sheet, tolerance=1e-4, start=optimum)
    assert report["iterations"] <= 1
    assert report["converged"]
    assert report["energy"] == pytest.approx(first["energy"], rel=1e-6)
    assert np.abs(again - optimum).max() < 1e-6


def test_another_start_reaches_the_same_optimum(sheet):
    solver = pb4u_cpp.Newton(sheet[0], sheet[1])
    rest, _, x_t, v_t, _ = sheet
    reference, a = _solve(solver, sheet, tolerance=1e-5, max_iterations=200)
    start = _bent(x_t + v_t, 0.01)   # float64: taken as it is
    other, b = _solve(solver, sheet, tolerance=1e-5, max_iterations=200, start=start)
    assert a["converged"] and b["converged"]
    assert b["start_energy"] > a["start_energy"]
    assert b["energy"] == pytest.approx(a["energy"], rel=1e-6)
    assert np.abs(other - reference).max() < 1e-5
    assert np.array_equal(other[: N + 1], rest[: N + 1])   # pins take their targets whatever the start
    assert solver.analyses == 1
    assert solver.factor_nonzeros >= 3 * len(rest) and solver.factor_flops > solver.factor_nonzeros


def test_one_iteration_from_a_start_point(sheet):
    solver = pb4u_cpp.Newton(sheet[0], sheet[1])
    start = _bent(sheet[2] + sheet[3], 0.01).astype(np.float32)
    for mode in ("eigen", "gauss_newton"):
        x, report = _solve(solver, sheet, start=start, max_iterations=1, tolerance=1e-12, bending_projection=mode)
        assert report["iterations"] == 1
        assert report["energy"] < report["start_energy"]
        times = report["timings_ms"]
        assert set(times) == {"contacts", "gradient", "hessian", "factorize", "solve", "line_search", "step",
                              "conversion"}
        assert all(v >= 0.0 for v in times.values())
        assert times["hessian"] + times["factorize"] + times["solve"] <= times["step"]
        assert not np.array_equal(x, start)


def test_bad_start_points_and_options_raise_value_errors(sheet):
    rest, faces = sheet[0], sheet[1]
    solver = pb4u_cpp.Newton(rest, faces)
    V = len(rest)
    with pytest.raises(ValueError, match=rf"start must be a real array of shape \({V}, 3\); got .*shape \({V - 1}, 3\)"):
        _solve(solver, sheet, start=np.zeros((V - 1, 3), np.float32))
    with pytest.raises(ValueError, match=r"shape \(169, 3\); got .*shape \(169, 2\)"):
        _solve(solver, sheet, start=np.zeros((V, 2), np.float32))
    with pytest.raises(ValueError, match="start must be a real array"):
        _solve(solver, sheet, start=[[0.0, 0.0, 0.0]] * V)
    with pytest.raises(ValueError, match="start must be a real array"):
        _solve(solver, sheet, start=np.zeros((V, 3), np.complex64))
    bad = np.array(rest, np.float64)
    bad[5, 1] = np.nan
    with pytest.raises(pb4u_cpp.Error, match="not finite"):
        _solve(solver, sheet, start=bad)
    with pytest.raises(ValueError, match="bending_projection must be 'eigen' or 'gauss_newton'"):
        _solve(solver, sheet, bending_projection="exact")
