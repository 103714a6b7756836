"""pb4u_cpp.BlockDescent: numpy in and out, a potential that falls every sweep, convergence to
Newton's optimum, pins held exactly, zero iterations doing nothing, and ValueError on bad shapes."""
from __future__ import annotations

import json

import numpy as np
import pytest

import pb4u_cpp
from pb4u.simulate import push_out_mesh


def sheet(n: int = 16, size: float = 0.5):
    """(n+1)² vertices on a square in the xz-plane and its 2n² triangles, facing +y."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = np.stack([size * j / n, np.zeros_like(i, float), size * i / n], -1).reshape(-1, 3).astype(np.float32)
    faces = []
    for a in range(n):
        for b in range(n):
            p = a * (n + 1) + b
            faces += [(p, p + n + 1, p + 1), (p + 1, p + n + 1, p + n + 2)]
    return v, np.asarray(faces, np.int32)


@pytest.fixture(scope="module")
def hanging():
    """The sheet with one edge pinned, starting at rest: it swings down under gravity."""
    v, f = sheet()
    pinned = np.zeros(len(v), bool)
    pinned[:17] = True
    return v, f, pinned


def potential(v, f, x, x_t, v_t):
    terms = pb4u_cpp.Energy(v, f).terms(x, x_t, v_t, collision_weight=5e5, friction=0.0)
    return sum(terms.values())


def test_step_returns_float32_positions_and_a_report(hanging):
    v, f, pinned = hanging
    vbd = pb4u_cpp.BlockDescent(v, f)
    assert vbd.num_colours == 4 and len(vbd.colours) == len(v)
    x, report = vbd.step(v, np.zeros_like(v), pinned=pinned, pin_targets=v, iterations=5, record_energy=True)
    assert x.dtype == np.float32 and x.shape == v.shape and np.isfinite(x).all()
    assert report["iterations"] == 5 and len(report["energy_history"]) == 6
    assert np.all(np.diff(report["energy_history"]) <= 0)
    assert np.array_equal(x[pinned], v[pinned])
    assert x[~pinned, 1].min() < 0   # the free part falls


def test_record_time_times_every_iteration_and_changes_nothing(hanging):
    v, f, pinned = hanging
    vbd = pb4u_cpp.BlockDescent(v, f)
    plain, untimed = vbd.step(v, np.zeros_like(v), pinned=pinned, pin_targets=v, iterations=6)
    assert untimed["sweep_ms"] == [] and untimed["iteration_ms"] == []
    x, report = vbd.step(v, np.zeros_like(v), pinned=pinned, pin_targets=v, iterations=6, record_time=True)
    assert np.array_equal(x, plain)   # the clock only watches
    sweeps, iterations = np.array(report["sweep_ms"]), np.array(report["iteration_ms"])
    assert len(sweeps) == len(iterations) == 6
    assert np.all(sweeps > 0) and np.all(iterations >= sweeps)   # an iteration holds its sweep


def test_converges_to_newtons_optimum(hanging):
    v, f, pinned = hanging
    v_t = np.zeros_like(v)
    newton = pb4u_cpp.Newton(v, f)
    x_opt, rep = newton.step(v, v_t, friction=0.0, pinned=pinned, pin_targets=v, tolerance=1e-3, max_iterations=100)
    assert rep["converged"]
    vbd = pb4u_cpp.BlockDescent(v, f)
    x, _ = vbd.step(v, v_t, friction=0.0, pinned=pinned, pin_targets=v, iterations=200)
    e0, e_opt, e = (potential(v, f, p, v, v_t) for p in (v + v_t, x_opt, x))
    assert e0 > e_opt
    assert (e - e_opt) / (e0 - e_opt) <= 1e-3


def test_refine_from_a_guess_and_zero_iterations(hanging):
    v, f, pinned = hanging
    rng = np.random.default_rng(1)
    guess = (v + rng.normal(0, 1e-3, v.shape)).astype(np.float32)
    vbd = pb4u_cpp.BlockDescent(v, f)
    same, report = vbd.step(v, np.zeros_like(v), x0=guess, iterations=0)
    assert report["iterations"] == 0 and np.array_equal(same, guess)
    better, report = vbd.step(v, np.zeros_like(v), x0=guess, iterations=10, record_energy=True)
    history = report["energy_history"]
    assert history[-1] < history[0]
    assert potential(v, f, better, v, np.zeros_like(v)) < potential(v, f, guess, v, np.zeros_like(v))


def test_body_contact_keeps_the_sheet_outside(hanging, body):
    bv, bf = body
    v, f, _ = hanging
    # the sheet 2 cm above the top of the head, falling 3 cm per frame: the prediction penetrates
    top = bv[np.argmax(bv[:, 1])]
    x_t = (v - v.mean(0) + top + np.array([0, 0.02, 0], np.float32)).astype(np.float32)
    v_t = np.tile(np.array([0, -0.03, 0], np.float32), (len(v), 1))
    query = pb4u_cpp.BodyQuery(bv, bf)
    x, _ = pb4u_cpp.BlockDescent(v, f).step(x_t, v_t, body_next=query, iterations=20)
    inside_before = query.closest(x_t + v_t, 1.0)["distance"] < 0
    assert inside_before.any()
    assert (query.closest(x, 1.0)["distance"] >= 0).all()


def test_bad_arguments_raise_value_error(hanging):
    v, f, pinned = hanging
    vbd = pb4u_cpp.BlockDescent(v, f)
    with pytest.raises(ValueError, match="x_t"):
        vbd.step(v[:5], np.zeros_like(v))
    with pytest.raises(ValueError, match="pinned"):
        vbd.step(v, np.zeros_like(v), pinned=pinned[:3], pin_targets=v)
    with pytest.raises(ValueError, match="pin_targets"):
        vbd.step(v, np.zeros_like(v), pinned=pinned)
    with pytest.raises(pb4u_cpp.Error, match="iterations"):
        vbd.step(v, np.zeros_like(v), iterations=-1)
    with pytest.raises(pb4u_cpp.Error, match="Chebyshev"):
        vbd.step(v, np.zeros_like(v), chebyshev_rho=1.5)


def test_simulator_refine_sweeps_each_step(root, body):
    """pb4u_cpp.Simulator(..., refine=N): the network's step then N sweeps on the solvers' potential,
    as pb4u_sim --refine N; the refined frame has a lower potential than the network's own, and pins
    stay at their targets."""
    from pb4u._paths import asset_path
    bv, bf = body
    mesh = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    v, f = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)
    query = pb4u_cpp.BodyQuery(bv, bf)
    weights = str(asset_path("pb4u_default.h5"))
    plain = pb4u_cpp.Simulator(weights, v, f, max_stretch=0, max_speed=0, drift_stretch=0, refine=0)
    refined = pb4u_cpp.Simulator(weights, v, f, max_stretch=0, max_speed=0, drift_stretch=0, refine=10)
    assert plain.refine == 0 and refined.refine == 10
    x_plain = plain.step(v, v, body=query, body_next=bv)
    x_refined = refined.step(v, v, body=query, body_next=bv)
    energy = pb4u_cpp.Energy(v, f)

    def total(x):
        c = query.closest(x, 0.03)
        contact = {"point": c["point"], "normal": c["normal"], "active": c["face"] >= 0}
        return sum(energy.terms(x, v, np.zeros_like(v), collision_weight=5e5, contact_next=contact,
                                friction=0.0).values())

    assert total(x_refined) < total(x_plain)
    mask = np.zeros(len(v), bool)
    mask[np.argsort(v[:, 1])[-20:]] = True
    refined.set_pins(mask, v)
    x = refined.step(v, v, body=query, body_next=bv)
    assert np.array_equal(x[mask], v[mask])
    with pytest.raises(ValueError, match="refine"):
        pb4u_cpp.Simulator(weights, v, f, refine=-1)


def test_simulator_refine_is_the_runs_own_step(tmp_path, root):
    """Stepped frame by frame, pb4u_cpp.Simulator(refine=N) computes what pb4u_sim --refine N does
    (the runner's stepper: start search, step filter, guard), bit for bit, pins included; and so
    does its rollout, which pushes the start out and holds the pins there as the run does."""
    from pb4u._paths import asset_path
    text = (f'[garment]\nmesh = "{asset_path("shirt.obj")}"\n[[garment.pin]]\nloop = "highest"\n'
            f'[body]\nmesh = "{asset_path("body.obj")}"\n[simulation]\nframes = 3\nrefine = 2\n')
    settings = pb4u_cpp.load_scene_text(text, tmp_path / "scene.toml")
    settings.outputs = [tmp_path / "run.pc2"]
    pb4u_cpp.run_simulation(settings, asset_path("pb4u_default.h5"))
    frames = pb4u_cpp.read_pc2(tmp_path / "run.pc2")[0]

    shirt = pb4u_cpp.load_mesh(asset_path("shirt.obj"))
    body = pb4u_cpp.load_mesh(asset_path("body.obj"))
    bv = np.asarray(body.vertices, np.float32)
    query = pb4u_cpp.BodyQuery(bv, body.faces)
    x, _ = push_out_mesh(query, shirt.vertices, shirt.vertices, shirt.faces)
    sim = pb4u_cpp.Simulator(asset_path("pb4u_default.h5"), shirt.vertices, shirt.faces, refine=2)
    mask = np.zeros(len(x), bool)
    mask[pb4u_cpp.pins_on_loop(pb4u_cpp.build_topology(shirt), x, "highest")] = True
    sim.set_pins(mask, x)
    gravity = [0.0, float(np.float32(-9.81)), 0.0]   # the scene's gravity is single precision
    prev = x.copy()
    assert np.array_equal(frames[0], x)
    for t in range(3):
        nxt = sim.step(x, prev, acceleration=gravity, body=query, body_next=bv)
        prev, x = x, nxt
        assert np.array_equal(frames[t + 1], x), t

    rolled = pb4u_cpp.Simulator(asset_path("pb4u_default.h5"), shirt.vertices, shirt.faces, refine=2)
    rolled.set_pins(mask, frames[0])
    run = rolled.rollout(np.asarray(shirt.vertices, np.float32), 3, acceleration=gravity, body_frames=bv[None],
                         body_faces=np.asarray(body.faces, np.int32))
    assert np.array_equal(run["positions"], frames)
    assert set(run["timings"]) == {"total"} and len(run["timings"]["total"]) == 3


def test_simulator_refine_takes_the_runs_automatic_substeps(tmp_path, root):
    """On a body moving 9 cm a frame, pb4u_cpp.Simulator(refine=N) takes pb4u_sim's automatic
    substeps (at least 4 a frame), to 1e-7 m (a fresh body index each frame here, the run's updated one);
    substep_motion=0 (one solve a step) gives other frames."""
    from pb4u._paths import asset_path
    body = pb4u_cpp.load_mesh(asset_path("body.obj"))
    bv = np.asarray(body.vertices, np.float32)
    poses = np.stack([bv + np.float32([0.09 * t, 0.0, 0.0]) for t in range(4)])
    motion = tmp_path / "sideways.pc2"
    pb4u_cpp.write_pc2(str(motion), poses)
    text = (f'[garment]\nmesh = "{asset_path("shirt.obj")}"\n[body]\nmesh = "{asset_path("body.obj")}"\n'
            f'motion = "file"\nmotion_file = "{motion}"\n[simulation]\nframes = 3\nrefine = 2\n')
    settings = pb4u_cpp.load_scene_text(text, tmp_path / "scene.toml")
    settings.outputs = [tmp_path / "run.pc2"]
    settings.stats_json = tmp_path / "run.json"
    pb4u_cpp.run_simulation(settings, asset_path("pb4u_default.h5"))
    frames = pb4u_cpp.read_pc2(tmp_path / "run.pc2")[0]
    counts = json.loads((tmp_path / "run.json").read_text())["frame_substeps"]   # 4 from the body, more as the
    assert sum(counts.values()) == 3 and min(map(int, counts)) == 4              # garment follows it

    shirt = pb4u_cpp.load_mesh(asset_path("shirt.obj"))
    gravity = [0.0, float(np.float32(-9.81)), 0.0]
    results = {}
    for motion_per_substep in (0.025, 0.0):
        sim = pb4u_cpp.Simulator(asset_path("pb4u_default.h5"), shirt.vertices, shirt.faces, refine=2,
                                 max_stretch=0, max_speed=0, drift_stretch=0, substep_motion=motion_per_substep)
        x, _ = push_out_mesh(pb4u_cpp.BodyQuery(poses[0], body.faces), shirt.vertices, shirt.vertices, shirt.faces)
        prev = x.copy()
        out = [x]
        for t in range(3):
            nxt = sim.step(x, prev, acceleration=gravity, body=pb4u_cpp.BodyQuery(poses[t], body.faces),
                           body_next=poses[t + 1])
            prev, x = x, nxt
            out.append(x)
        results[motion_per_substep] = np.stack(out)
    assert np.allclose(results[0.025], frames, rtol=0, atol=1e-7)
    assert not np.allclose(results[0.0][1:], frames[1:], rtol=0, atol=1e-4)
    with pytest.raises(ValueError, match="substep_motion"):
        pb4u_cpp.Simulator(asset_path("pb4u_default.h5"), shirt.vertices, shirt.faces, refine=2, substep_motion=-1)


def test_automatic_substeps_follow_the_garments_motion_near_the_body(root):
    """A garment moving 9 cm a frame on a still body takes 4 substeps (its motion carries on into the
    frame); the same garment at rest takes one, and so does one falling 9 cm a frame clear of the body."""
    from pb4u._paths import asset_path
    body = pb4u_cpp.load_mesh(asset_path("body.obj"))
    bv = np.asarray(body.vertices, np.float32)
    query = pb4u_cpp.BodyQuery(bv, body.faces)
    shirt = pb4u_cpp.load_mesh(asset_path("shirt.obj"))
    x, _ = push_out_mesh(query, shirt.vertices, shirt.vertices, shirt.faces)
    lifted = x + np.float32([0.0, 2.0, 0.0])
    sim = pb4u_cpp.Simulator(asset_path("pb4u_default.h5"), shirt.vertices, shirt.faces, refine=1,
                             max_stretch=0, max_speed=0, drift_stretch=0)
    for start, prev, substeps in ((x, x - np.float32([0.0, 0.0, 0.09]), 4), (x, x, 1),
                                  (lifted, lifted + np.float32([0.0, 0.09, 0.0]), 1)):
        sim.step(start, prev, body=query, body_next=bv)
        assert sim.substeps == substeps


def test_start_search_keeps_the_lowest_start(hanging):
    """start_search: a torn guess is dropped for the inertial prediction (or it moved by gravity),
    a guess close to the optimum is kept; without x0 it has nothing to compare."""
    v, f, pinned = hanging
    vbd = pb4u_cpp.BlockDescent(v, f)
    rest = np.zeros_like(v)
    torn = (v + np.random.default_rng(2).normal(0, 0.05, v.shape)).astype(np.float32)
    _, report = vbd.step(v, rest, x0=torn, iterations=2, pinned=pinned, pin_targets=v, start_search=True)
    assert report["start"] in ("inertial", "accelerated")
    good, _ = vbd.step(v, rest, iterations=200, pinned=pinned, pin_targets=v)
    _, report = vbd.step(v, rest, x0=good, iterations=2, pinned=pinned, pin_targets=v, start_search=True)
    assert report["start"] == "guess"
    _, report = vbd.step(v, rest, x0=torn, iterations=2, pinned=pinned, pin_targets=v)
    assert report["start"] == "guess"
    with pytest.raises(ValueError, match="x0"):
        vbd.step(v, rest, iterations=2, start_search=True)


def test_start_sweeps_judge_the_starts_by_what_the_sweeps_make_of_them(hanging):
    """start_sweeps N: each start is judged by the potential after N iterations from it. A guess near
    the optimum with 0.3 mm of noise has a higher potential than the inertial prediction moved by
    gravity, so the search by potential drops it, but two sweeps remove the noise and leave it the
    lowest: the search by sweeps keeps it, and ends lower."""
    v, f, pinned = hanging
    vbd = pb4u_cpp.BlockDescent(v, f)
    rest = np.zeros_like(v)
    good, _ = vbd.step(v, rest, iterations=200, pinned=pinned, pin_targets=v)
    noisy = (good + 3e-4 * np.random.default_rng(3).standard_normal(v.shape)).astype(np.float32)
    noisy[pinned] = v[pinned]
    common = dict(iterations=10, pinned=pinned, pin_targets=v, start_search=True)
    by_potential, r0 = vbd.step(v, rest, x0=noisy, **common)
    by_sweeps, r2 = vbd.step(v, rest, x0=noisy, start_sweeps=2, **common)
    assert r0["start"] == "accelerated" and r2["start"] == "guess"
    assert potential(v, f, by_sweeps, v, rest) < potential(v, f, by_potential, v, rest)
    # the rule itself: the start whose 2 iterations end lowest
    fall = (v + np.float32([0.0, -9.81 / 900, 0.0])).astype(np.float32)
    fall[pinned] = v[pinned]
    after = {name: potential(v, f, vbd.step(v, rest, x0=x, iterations=2, pinned=pinned, pin_targets=v)[0], v, rest)
             for name, x in (("guess", noisy), ("inertial", v), ("accelerated", fall))}
    assert min(after, key=after.get) == "guess"
    with pytest.raises(pb4u_cpp.Error, match="start_sweeps"):
        vbd.step(v, rest, x0=noisy, start_sweeps=-1, **common)


def test_rigid_shift_moves_a_free_garment_back_in_one_sweep():
    """rigid_shift (on by default, off with pins): a free sheet carried 4 cm off its frame's optimum
    comes back in one sweep with the shift, not without it; report['shift'] is how far it moved."""
    v, f = sheet()
    v_t = (0.003 * np.random.default_rng(5).standard_normal(v.shape)).astype(np.float32)
    newton = pb4u_cpp.Newton(v, f)
    x_opt, rep = newton.step(v, v_t, friction=0.0, tolerance=1e-6, max_iterations=100)
    assert rep["converged"]
    offset = np.float32([0.0, 0.04, 0.01])
    vbd = pb4u_cpp.BlockDescent(v, f)
    x, report = vbd.step(v, v_t, x0=x_opt + offset, friction=0.0, iterations=1, chebyshev_rho=0.0)
    assert report["shift"] == pytest.approx(float(np.linalg.norm(offset)), rel=1e-4)
    assert np.abs(x - x_opt).max() < 1e-4
    x, report = vbd.step(v, v_t, x0=x_opt + offset, friction=0.0, iterations=1, chebyshev_rho=0.0,
                         rigid_shift=False)
    assert report["shift"] == 0.0 and np.abs(x - x_opt).max() > 0.01
    pinned = np.zeros(len(v), bool)
    pinned[0] = True
    _, report = vbd.step(v, v_t, x0=x_opt + offset, friction=0.0, iterations=1, pinned=pinned, pin_targets=x_opt)
    assert report["shift"] == 0.0


def test_simulator_refined_guard_checks_the_refined_result(root, body):
    """With refine, a network step that tears the garment is not where the sweeps start, and the
    guard (at its defaults) checks the refined result: the frame passes and says where it started."""
    from pb4u._paths import asset_path
    import h5py
    import shutil
    import tempfile
    bv, bf = body
    mesh = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    v, f = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)
    query = pb4u_cpp.BodyQuery(bv, bf)
    with tempfile.TemporaryDirectory() as tmp:
        loud = f"{tmp}/loud.h5"
        shutil.copy(asset_path("pb4u_default.h5"), loud)
        with h5py.File(loud, "r+") as h:   # every update 1,000 times too large
            h.attrs["config.output_scale"] = float(h.attrs["config.output_scale"]) * 1000
        from pb4u.weights import seal
        seal(loud)
        with pytest.raises(pb4u_cpp.DivergenceError):
            pb4u_cpp.Simulator(loud, v, f, refine=0).step(v, v, body=query, body_next=bv)
        refined = pb4u_cpp.Simulator(loud, v, f, refine=3)
        x = refined.step(v, v, body=query, body_next=bv)
        assert refined.start != "network"
        assert refined.health["max_stretch"] < 1.5 and np.isfinite(x).all()


def test_extra_sweeps_go_on_where_a_solve_is_stretched(hanging):
    """extra_sweeps_above: a refined step whose sweeps leave an edge past the limit gets extra_sweeps
    more, once: lower potential and stretch than the sweeps alone; below the limit, or with the
    limit off, the step is the plain one to the bit."""
    from pb4u._paths import asset_path
    v, f, _ = hanging
    weights = str(asset_path("pb4u_default.h5"))
    stretched = (v * np.float32(1.3)).astype(np.float32)   # every edge 1.3 times its rest length, at rest
    guard = dict(max_stretch=0, max_speed=0, drift_stretch=0)

    def largest_stretch(x):
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        return float((np.linalg.norm(x[e[:, 1]] - x[e[:, 0]], axis=1) / np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)).max())

    plain = pb4u_cpp.Simulator(weights, v, f, refine=1, extra_sweeps_above=0, **guard)
    x_plain = plain.step(stretched, stretched)
    assert plain.extra_sweep_solves == 0 and largest_stretch(x_plain) > 1.1
    more = pb4u_cpp.Simulator(weights, v, f, refine=1, extra_sweeps_above=1.1, extra_sweeps=30, **guard)
    x_more = more.step(stretched, stretched)
    assert more.extra_sweep_solves == 1
    # without a body the step filter has nothing to correct: the check after it never sweeps
    after = pb4u_cpp.Simulator(weights, v, f, refine=1, extra_sweeps_above=1.1, extra_sweeps=30,
                               extra_sweeps_after_filter=True, **guard)
    assert np.array_equal(after.step(stretched, stretched), x_more) and after.extra_sweep_solves == 1
    assert largest_stretch(x_more) < largest_stretch(x_plain)
    assert potential(v, f, x_more, stretched, np.zeros_like(v)) < potential(v, f, x_plain, stretched, np.zeros_like(v))
    for quiet in (pb4u_cpp.Simulator(weights, v, f, refine=1, extra_sweeps_above=5.0, **guard),
                  pb4u_cpp.Simulator(weights, v, f, refine=1, extra_sweeps_above=1.1, extra_sweeps=0, **guard)):
        assert np.array_equal(quiet.step(stretched, stretched), x_plain) and quiet.extra_sweep_solves == 0
    for bad in ({"extra_sweeps_above": 0.5}, {"extra_sweeps_above": 1.2, "extra_sweeps": -2}):
        with pytest.raises(ValueError, match="extra_sweeps"):
            pb4u_cpp.Simulator(weights, v, f, refine=1, **bad)
    with pytest.raises(ValueError, match="step_filter_graze"):
        pb4u_cpp.Simulator(weights, v, f, refine=1, step_filter_graze=0.5)
