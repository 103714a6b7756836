"""pb4u_sim's solvers: --refine N (block descent after each network step), --solver vbd with
--vbd-iters, the same from a scene file ([simulation] solver, refine, vbd_iterations), and one line
on stderr with exit code 1 for combinations that make no sense."""
from __future__ import annotations

import json
import subprocess

import h5py
import numpy as np
import pytest

import pb4u_cpp



def run(binary, *args, timeout=300):
    return subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True, timeout=timeout)


def simulate(sim_binary, root, garment, out_dir, *extra, frames=3):
    stats_path, h5_path = out_dir / "stats.json", out_dir / "run.h5"
    result = run(sim_binary, "--garment", garment, "--body", root / "assets" / "body.obj", "--frames", frames,
                 "--threads", 1, "--stats-json", stats_path, "--out", h5_path, *extra)
    assert result.returncode == 0, result.stderr
    with h5py.File(h5_path, "r") as f:
        positions = f["garment/positions"][...]
    return json.loads(stats_path.read_text()), positions


def write_scene(tmp_path, garment, simulation, body=None):
    """A scene file of 2 frames with these [simulation] lines, the garment and (optionally) a body."""
    scene = tmp_path / "scene.toml"
    text = f'[simulation]\nframes = 2\n{simulation}\n[garment]\nmesh = "{garment}"\n'
    scene.write_text(text + (f'[body]\nmesh = "{body}"\n' if body else ""))
    return scene


def run_scene(sim_binary, scene, tmp_path, *extra):
    """pb4u_sim on a scene file with 1 thread: its statistics (the run must succeed)."""
    result = run(sim_binary, "--scene", scene, "--threads", 1, "--stats-json", tmp_path / "s.json", *extra)
    assert result.returncode == 0, result.stderr
    return json.loads((tmp_path / "s.json").read_text())


def test_refine_zero_is_the_network_alone(sim_binary, root, small_garment, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    import pb4u_cpp
    default, x_default = simulate(sim_binary, root, small_garment, tmp_path / "a")
    zero, x_zero = simulate(sim_binary, root, small_garment, tmp_path / "b", "--refine", 0)
    shipped = pb4u_cpp.load_weights(str(root / "assets" / "pb4u_default.h5")).config.refine
    assert default["solver"] == zero["solver"] == "gnn" and "refine" not in zero and "vbd" not in zero["stage_ms"]
    if shipped == 0:
        assert np.array_equal(x_default, x_zero)
    else:   # the shipped weights' own refinement is the default
        assert default["refine"] == shipped and not np.array_equal(x_default[1:], x_zero[1:])


def test_refine_lowers_the_networks_energy(sim_binary, root, small_garment, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    plain, x_plain = simulate(sim_binary, root, small_garment, tmp_path / "a", "--refine", 0)
    refined, x_refined = simulate(sim_binary, root, small_garment, tmp_path / "b", "--refine", 5)
    assert refined["solver"] == "gnn" and refined["refine"] == 5
    assert "vbd" in refined["stage_ms"] and "propagation" in refined["stage_ms"]
    assert not np.array_equal(x_plain[1:], x_refined[1:])
    # each frame starts from its own history, so compare the first frame, where both start alike
    assert refined["per_frame"]["energy_total"][0] < plain["per_frame"]["energy_total"][0]
    assert refined["penetration_max"] <= plain["penetration_max"] + 1e-9


def test_vbd_solver_alone(sim_binary, root, small_garment, tmp_path):
    stats, x = simulate(sim_binary, root, small_garment, tmp_path, "--solver", "vbd", "--vbd-iters", 6)
    assert stats["solver"] == "vbd" and stats["vbd_iterations"] == 6
    assert "vbd" in stats["stage_ms"] and "propagation" not in stats["stage_ms"]
    assert np.isfinite(x).all() and x.shape[0] == 4
    assert stats["stretch_max"] < 1.5 and stats["penetration_max"] < 0.01


def test_rigid_shift_can_be_turned_off(sim_binary, root, small_garment, tmp_path):
    """--rigid-shift off (on by default): block descent's sweeps without the whole garment's
    translation before each, so the frames differ; a scene file says the same."""
    (tmp_path / "on").mkdir(), (tmp_path / "off").mkdir(), (tmp_path / "scene").mkdir()
    _, on = simulate(sim_binary, root, small_garment, tmp_path / "on", "--solver", "vbd", "--vbd-iters", 4)
    _, off = simulate(sim_binary, root, small_garment, tmp_path / "off", "--solver", "vbd", "--vbd-iters", 4,
                      "--rigid-shift", "off")
    assert np.isfinite(on).all() and np.isfinite(off).all()
    assert not np.array_equal(on, off)
    scene = write_scene(tmp_path / "scene", small_garment, 'solver = "vbd"\nvbd_iterations = 4\nrigid_shift = false',
                        root / "assets" / "body.obj")
    h5 = tmp_path / "scene" / "run.h5"
    assert run(sim_binary, "--scene", scene, "--threads", 1, "--frames", 3, "--out", h5).returncode == 0
    with h5py.File(h5, "r") as f:
        assert np.array_equal(f["garment/positions"][...], off)


def test_start_sweeps_from_the_flag_and_the_scene_file(sim_binary, root, small_garment, tmp_path):
    """--start-sweeps N (scene: start_sweeps = N): the refinement's start search judges the network's
    step and the inertial prediction by the potential after N sweeps from each; the flag and the
    file give the same frames, and a negative count is refused with one line naming it."""
    for d in ("flag", "scene"):
        (tmp_path / d).mkdir()
    stats, flag = simulate(sim_binary, root, small_garment, tmp_path / "flag", "--refine", 3, "--start-sweeps", 2)
    assert stats["refine"] == 3 and np.isfinite(flag).all()
    scene = write_scene(tmp_path / "scene", small_garment, "refine = 3\nstart_sweeps = 2", root / "assets" / "body.obj")
    h5 = tmp_path / "scene" / "run.h5"
    assert run(sim_binary, "--scene", scene, "--threads", 1, "--frames", 3, "--out", h5).returncode == 0
    with h5py.File(h5, "r") as f:
        assert np.array_equal(f["garment/positions"][...], flag)
    bad = run(sim_binary, "--scene", write_scene(tmp_path, small_garment, "refine = 3\nstart_sweeps = -1"))
    assert bad.returncode == 1 and "start_sweeps" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    settings = pb4u_cpp.load_scene_text(f'[garment]\nmesh = "{small_garment}"\n[simulation]\nrefine = 3\n'
                                        'start_sweeps = 2\n', tmp_path / "sweeps.toml")
    assert settings.start_sweeps == 2 and pb4u_cpp.RunSettings().start_sweeps == 0


def test_scene_file_chooses_the_solver(sim_binary, root, small_garment, tmp_path):
    body = root / "assets" / "body.obj"
    stats = run_scene(sim_binary, write_scene(tmp_path, small_garment, 'solver = "vbd"\nvbd_iterations = 4', body), tmp_path)
    assert stats["solver"] == "vbd" and stats["vbd_iterations"] == 4 and stats["frames"] == 2
    scene = write_scene(tmp_path, small_garment, "refine = 3", body)
    stats = run_scene(sim_binary, scene, tmp_path)
    assert stats["solver"] == "gnn" and stats["refine"] == 3
    # a flag overrides the file: --refine 0 turns the file's refinement off
    assert "refine" not in run_scene(sim_binary, scene, tmp_path, "--refine", 0)


@pytest.mark.parametrize("scene_lines, needle", [
    ('solver = "vdb"', "solver"),
    ("refine = -1", "refine"),
    ('solver = "newton"\nrefine = 2', "refine"),
    ("vbd_iterations = 0", "vbd_iterations"),
])
def test_bad_scene_solver_keys(sim_binary, small_garment, tmp_path, scene_lines, needle):
    result = run(sim_binary, "--scene", write_scene(tmp_path, small_garment, scene_lines))
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pb4u_sim: error:") and needle in lines[0]


@pytest.mark.parametrize("flags, needle", [
    (["--solver", "vbd", "--refine", "2"], "--refine"),
    (["--solver", "newton", "--refine", "1"], "--refine"),
    (["--vbd-iters", "5"], "--vbd-iters"),
])
def test_bad_solver_flags(sim_binary, small_garment, tmp_path, flags, needle):
    out = tmp_path / "out.pc2"
    result = run(sim_binary, "--garment", small_garment, "--frames", 2, "--out", out, *flags)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pb4u_sim: error:") and needle in lines[0]
    assert not out.exists()


def test_substeps_and_the_step_filter_are_reported(sim_binary, root, small_garment, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    stats, x = simulate(sim_binary, root, small_garment, tmp_path / "a", "--solver", "vbd", "--vbd-iters", 4,
                        "--substeps", 3)
    assert stats["substeps"] == 3 and stats["step_filter_corrections"] >= 0
    assert np.isfinite(x).all() and stats["stretch_max"] < 1.5
    off, _ = simulate(sim_binary, root, small_garment, tmp_path / "b", "--solver", "vbd", "--vbd-iters", 4,
                      "--step-filter", "off")
    assert "substeps" not in off and "step_filter_corrections" not in off


@pytest.mark.parametrize("graze", [None, "0"])
def test_the_step_filter_keeps_a_fast_body_from_passing_through_the_garment(sim_binary, root, small_garment, tmp_path,
                                                                             graze):
    """The body rises through a still garment at 9 m/s (0.3 m a frame); without the step filter,
    block descent's contacts at t+1 find vertices already beyond the surface and leave them inside.
    Letting shallow chords through (--step-filter-graze, 2 mm by default) keeps that, as does
    correcting every entry (0)."""
    import pb4u_cpp
    body = pb4u_cpp.load_mesh(str(root / "assets" / "body.obj"))
    bv = np.asarray(body.vertices, np.float32)
    frames = np.stack([bv + np.float32([0.0, 0.3 * t - 0.9, 0.0]) for t in range(5)])
    motion = tmp_path / "rise.pc2"
    pb4u_cpp.write_pc2(str(motion), frames)   # one sample a frame
    common = ["--garment", small_garment, "--body", root / "assets" / "body.obj", "--body-motion", motion,
              "--frames", 4, "--threads", 1, "--solver", "vbd", "--vbd-iters", 10, "--max-stretch", 0,
              "--drift-stretch", 0, "--max-speed", 0, "--substep-motion", 0]   # one solve a frame: the filter alone
    if graze is not None:
        common += ["--step-filter-graze", graze]
    inside = {}
    for mode in ("on", "off"):
        stats_path = tmp_path / f"{mode}.json"
        result = run(sim_binary, *common, "--step-filter", mode, "--stats-json", stats_path)
        assert result.returncode == 0, result.stderr
        stats = json.loads(stats_path.read_text())
        inside[mode] = max(stats["per_frame"]["penetration"])
        if mode == "on":
            assert stats["step_filter_corrections"] > 0
    assert inside["on"] == 0.0
    assert inside["off"] > 0.002


@pytest.mark.parametrize("flags, needle", [
    (["--substeps", "2", "--refine", "0"], "--substeps"),
    (["--substeps", "0", "--solver", "vbd"], "--substeps"),
    (["--step-filter", "maybe", "--solver", "vbd"], "--step-filter"),
    (["--step-filter-graze", "-1", "--solver", "vbd"], "--step-filter-graze"),
    (["--rigid-shift", "maybe", "--solver", "vbd"], "--rigid-shift"),
    (["--extra-sweeps-above", "0.5", "--solver", "vbd"], "extra sweeps"),
    (["--extra-sweeps", "-3", "--solver", "vbd"], "--extra-sweeps"),
])
def test_bad_substep_flags(sim_binary, small_garment, tmp_path, flags, needle):
    result = run(sim_binary, "--garment", small_garment, "--frames", 2, "--out", tmp_path / "o.pc2", *flags)
    assert result.returncode != 0
    assert needle in result.stderr


def test_scene_file_sets_substeps_and_the_filter(sim_binary, root, small_garment, tmp_path):
    body = root / "assets" / "body.obj"
    scene = write_scene(tmp_path, small_garment, 'solver = "vbd"\nvbd_iterations = 3\nsubsteps = 2\nstep_filter = false', body)
    stats = run_scene(sim_binary, scene, tmp_path)
    assert stats["substeps"] == 2 and "step_filter_corrections" not in stats
    settings = pb4u_cpp.load_scene_text(f'[garment]\nmesh = "{small_garment}"\n[simulation]\nstep_filter_graze = 0.005\n',
                                        tmp_path / "graze.toml")
    assert settings.step_filter_graze == pytest.approx(0.005)
    default = pb4u_cpp.load_scene_text(f'[garment]\nmesh = "{small_garment}"\n', tmp_path / "plain.toml")
    assert default.step_filter_graze == pytest.approx(0.002)
    extra = pb4u_cpp.load_scene_text(f'[garment]\nmesh = "{small_garment}"\n[simulation]\nextra_sweeps_above = 1.4\n'
                                     'extra_sweeps = 12\n', tmp_path / "extra.toml")
    assert extra.extra_sweeps_above == pytest.approx(1.4) and extra.extra_sweeps == 12
    assert default.extra_sweeps_above == pytest.approx(1.4) and default.extra_sweeps == -1
    for key, value in (("extra_sweeps_above", "0.9"), ("extra_sweeps", "-2")):
        with pytest.raises(pb4u_cpp.Error, match=key):
            pb4u_cpp.load_scene_text(f'[garment]\nmesh = "{small_garment}"\n[simulation]\n{key} = {value}\n',
                                     tmp_path / "bad_extra.toml")
    with pytest.raises(pb4u_cpp.Error, match="step_filter_graze"):
        pb4u_cpp.load_scene_text(f'[garment]\nmesh = "{small_garment}"\n[simulation]\nstep_filter_graze = -1\n',
                                 tmp_path / "bad.toml")
    result = run(sim_binary, "--scene", write_scene(tmp_path, small_garment, "substeps = 2\nrefine = 0"))
    assert result.returncode == 1 and "substeps" in result.stderr


def test_refinement_divides_into_substeps(sim_binary, root, small_garment, tmp_path):
    """--refine N --substeps S: each substep's sweeps start from its share of the network's step."""
    for name in ("one", "three"):
        (tmp_path / name).mkdir()
    one, x1 = simulate(sim_binary, root, small_garment, tmp_path / "one", "--refine", 3, "--friction", 0.5)
    three, x3 = simulate(sim_binary, root, small_garment, tmp_path / "three", "--refine", 3, "--friction", 0.5,
                         "--substeps", 3)
    assert one.get("substeps", 1) == 1 and three["substeps"] == 3
    assert np.isfinite(x3).all() and three["stretch_max"] < 1.5
    assert not np.array_equal(x1, x3)


def sideways_body(root, tmp_path, step, frames=3):
    """A point cache of the shipped body moving sideways by `step` metres a frame."""
    import pb4u_cpp
    bv = np.asarray(pb4u_cpp.load_mesh(str(root / "assets" / "body.obj")).vertices, np.float32)
    path = tmp_path / "sideways.pc2"
    pb4u_cpp.write_pc2(str(path), np.stack([bv + np.float32([step * t, 0.0, 0.0]) for t in range(frames + 1)]))
    return path


def test_automatic_substeps_follow_the_bodys_motion(sim_binary, root, small_garment, tmp_path):
    """Each frame takes one substep per --substep-motion metres that the body moves near the garment
    (default 2.5 cm), at least --substeps and at most --max-substeps; a still body takes one. One
    frame from rest, so that only the body moves (later frames count the garment's motion too)."""
    motion = sideways_body(root, tmp_path, 0.09)   # 9 cm a frame: 4 substeps of 2.25 cm
    free = ["--max-stretch", 0, "--drift-stretch", 0, "--max-speed", 0]

    def substeps(*flags, solver=("--solver", "vbd", "--vbd-iters", 2), moving=True):
        path = tmp_path / "s.json"
        result = run(sim_binary, "--garment", small_garment, "--body", root / "assets" / "body.obj",
                     *(["--body-motion", motion] if moving else []), "--frames", 1, "--threads", 1,
                     "--stats-json", path, *solver, *free, *flags)
        assert result.returncode == 0, result.stderr
        stats = json.loads(path.read_text())
        return stats.get("frame_substeps"), stats.get("substeps", 1)

    assert substeps() == ({"4": 1}, 4)
    assert substeps(solver=("--refine", 2)) == ({"4": 1}, 4)
    assert substeps(solver=("--solver", "newton", "--newton-iters", 2)) == ({"4": 1}, 4)
    assert substeps("--substep-motion", 0.05) == ({"2": 1}, 2)
    assert substeps("--max-substeps", 3) == ({"3": 1}, 3)
    assert substeps("--substeps", 6) == ({"6": 1}, 6)
    assert substeps("--substep-motion", 0) == (None, 1)
    assert substeps(moving=False) == ({"1": 1}, 1)
    assert substeps(solver=("--refine", 0)) == (None, 1)   # the network alone steps whole frames


def test_automatic_substeps_hold_a_fast_body(sim_binary, root, small_garment, tmp_path):
    """The body jumps sideways to 3 m/s (0.1 m a frame) inside the garment: with one block descent
    solve a frame an edge stretches past 2 (2.26 when written); with the automatic substeps (4 a
    frame) none passes 1.5 (1.40). The extra sweeps, which also help there (1.61 with one solve a
    frame), are off so that the substeps are measured alone."""
    motion = sideways_body(root, tmp_path, 0.1, frames=4)
    common = ["--garment", small_garment, "--body", root / "assets" / "body.obj", "--body-motion", motion,
              "--frames", 4, "--threads", 1, "--solver", "vbd", "--vbd-iters", 10, "--extra-sweeps-above", 0]
    stretch = {}
    for name, flags in (("one", ["--substep-motion", 0]), ("auto", [])):
        path = tmp_path / f"{name}.json"
        result = run(sim_binary, *common, "--max-stretch", 0, "--drift-stretch", 0, "--max-speed", 0,
                     "--stats-json", path, *flags)
        assert result.returncode == 0, result.stderr
        stretch[name] = json.loads(path.read_text())["stretch_max"]
    assert stretch["auto"] < 1.5 and stretch["one"] > 2.0, stretch


def test_scene_file_sets_automatic_substeps(sim_binary, root, small_garment, tmp_path):
    body = root / "assets" / "body.obj"
    motion = sideways_body(root, tmp_path, 0.09)
    scene = write_scene(tmp_path, small_garment, 'solver = "vbd"\nvbd_iterations = 2\nsubstep_motion = 0.05\n'
                        'max_substeps = 16', body)
    scene.write_text(scene.read_text() + f'motion = "file"\nmotion_file = "{motion}"\n')
    counts = run_scene(sim_binary, scene, tmp_path)["frame_substeps"]   # 2 from the body, more as the garment follows
    assert sum(counts.values()) == 2 and min(map(int, counts)) == 2
    for line, needle in (("substep_motion = -1", "substep_motion"), ("max_substeps = 0", "max_substeps")):
        result = run(sim_binary, "--scene", write_scene(tmp_path, small_garment, line, body))
        assert result.returncode == 1 and needle in result.stderr, result.stderr


@pytest.mark.parametrize("flags, needle", [
    (["--max-substeps", "0", "--solver", "vbd"], "--max-substeps"),
    (["--substep-motion", "-0.1", "--solver", "vbd"], "--substep-motion"),
])
def test_bad_automatic_substep_flags(sim_binary, small_garment, tmp_path, flags, needle):
    result = run(sim_binary, "--garment", small_garment, "--frames", 2, "--out", tmp_path / "o.pc2", *flags)
    assert result.returncode != 0 and needle in result.stderr
    assert not (tmp_path / "o.pc2").exists()


def test_divergence_names_the_solver(sim_binary, root, small_garment, tmp_path):
    """A run stopped by the guard says which solver diverged and what fits it."""
    for flags, needle in ((["--solver", "vbd", "--vbd-iters", 1], "Block descent (1 sweeps a frame"),
                          (["--refine", 1], "refined by 1 block descent"),
                          (["--refine", 0], "The network cannot handle")):
        result = run(sim_binary, "--garment", small_garment, "--body", root / "assets" / "body.obj", "--frames", 3,
                     "--threads", 1, "--max-stretch", 1.0001, "--out", tmp_path / "o.pc2", *flags)
        assert result.returncode == 1
        assert needle in result.stderr and "diverged at frame 1" in result.stderr, result.stderr
        assert not (tmp_path / "o.pc2").exists()


def test_the_weights_own_refinement_is_the_default(sim_binary, root, small_garment, tmp_path):
    """A weight file trained for refinement (config.refine) runs with it unless told otherwise;
    one written before (no such attribute) is the network alone; other solvers ignore it."""
    import dataclasses
    import pb4u_cpp
    from pb4u.weights import load_weights, save_weights
    model, _ = load_weights(root / "assets" / "pb4u_default.h5")
    model.config = dataclasses.replace(model.config, refine=3)
    weights = tmp_path / "refined.h5"
    save_weights(model, weights)
    assert pb4u_cpp.load_weights(str(weights)).config.refine == 3
    with h5py.File(root / "assets" / "pb4u_default.h5", "r") as f:
        old = "config.refine" not in f.attrs
    if old:
        assert pb4u_cpp.load_weights(str(root / "assets" / "pb4u_default.h5")).config.refine == 0
    for name in ("own", "off", "explicit", "vbd"):
        (tmp_path / name).mkdir()
    own, x_own = simulate(sim_binary, root, small_garment, tmp_path / "own", "--weights", weights)
    assert own["refine"] == 3 and "vbd" in own["stage_ms"]
    explicit, x_explicit = simulate(sim_binary, root, small_garment, tmp_path / "explicit", "--weights", weights,
                                    "--refine", 3)
    assert np.array_equal(x_own, x_explicit)
    off, x_off = simulate(sim_binary, root, small_garment, tmp_path / "off", "--weights", weights, "--refine", 0)
    assert "refine" not in off and not np.array_equal(x_own[1:], x_off[1:])
    vbd, _ = simulate(sim_binary, root, small_garment, tmp_path / "vbd", "--weights", weights, "--solver", "vbd",
                      "--vbd-iters", 2)
    assert vbd["solver"] == "vbd" and "refine" not in vbd
    mesh = pb4u_cpp.load_mesh(str(small_garment))
    assert pb4u_cpp.Simulator(str(weights), mesh.vertices, mesh.faces).refine == 3
    assert pb4u_cpp.Simulator(str(weights), mesh.vertices, mesh.faces, refine=0).refine == 0
    scene = write_scene(tmp_path, small_garment, f'weights = "{weights}"\nrefine = 0')
    assert "refine" not in run_scene(sim_binary, scene, tmp_path)


def test_extra_sweeps_are_counted_in_the_statistics(sim_binary, root, small_garment, tmp_path):
    body = root / "assets" / "body.obj"
    plain = run_scene(sim_binary, write_scene(tmp_path, small_garment, 'solver = "vbd"\nvbd_iterations = 1', body),
                      tmp_path, "--extra-sweeps-above", "0")
    assert "extra_sweep_solves" not in plain   # off
    default = run_scene(sim_binary, write_scene(tmp_path, small_garment, 'solver = "vbd"\nvbd_iterations = 1', body),
                        tmp_path)
    assert default["extra_sweep_solves"] >= 0   # on by default
    low = run_scene(sim_binary, write_scene(tmp_path, small_garment, 'solver = "vbd"\nvbd_iterations = 1', body),
                    tmp_path, "--extra-sweeps-above", "1.000001", "--extra-sweeps", "3")
    assert low["extra_sweep_solves"] >= 1
    high = run_scene(sim_binary, write_scene(tmp_path, small_garment, 'solver = "vbd"\nvbd_iterations = 1', body),
                     tmp_path, "--extra-sweeps-above", "50")
    assert high["extra_sweep_solves"] == 0


def test_extra_sweeps_after_the_step_filter(sim_binary, root, small_garment, tmp_path):
    """The body rises through the garment at 4.5 m/s: the step filter puts the vertices it swept over
    back on its surface while their neighbours stay where the sweeps left them, which stretches
    edges past the limit after a solve that had checked below it. --extra-sweeps-after-filter
    checks the filter's result too and sweeps on from there: those solves are counted on their own,
    and every frame ends less stretched; off, or with the extra sweeps off, none run."""
    body = pb4u_cpp.load_mesh(str(root / "assets" / "body.obj"))
    bv = np.asarray(body.vertices, np.float32)
    motion = tmp_path / "rise.pc2"
    pb4u_cpp.write_pc2(str(motion), np.stack([bv + np.float32([0.0, 0.15 * t - 0.9, 0.0]) for t in range(5)]))
    common = ["--garment", small_garment, "--body", root / "assets" / "body.obj", "--body-motion", motion,
              "--frames", 4, "--threads", 1, "--solver", "vbd", "--vbd-iters", 10, "--max-stretch", 0,
              "--drift-stretch", 0, "--max-speed", 0, "--substep-motion", 0]
    stats = {}
    for name, extra in (("before", ["--extra-sweeps-above", 1.2, "--extra-sweeps-after-filter", "off"]),
                        ("after", ["--extra-sweeps-above", 1.2]),   # on by default
                        ("none", ["--extra-sweeps-above", 0, "--extra-sweeps-after-filter", "on"])):
        path = tmp_path / f"{name}.json"
        result = run(sim_binary, *common, *extra, "--stats-json", path)
        assert result.returncode == 0, result.stderr
        stats[name] = json.loads(path.read_text())
    before, after = stats["before"], stats["after"]
    assert before["extra_sweep_solves"] >= 1 and before["extra_sweep_solves_after_filter"] == 0
    assert after["extra_sweep_solves"] == before["extra_sweep_solves"] and after["extra_sweep_solves_after_filter"] >= 1
    assert "extra_sweep_solves_after_filter" not in stats["none"]
    stretch_before, stretch_after = before["per_frame"]["stretch"], after["per_frame"]["stretch"]
    assert max(stretch_after) < max(stretch_before) - 0.05
    assert all(a <= b + 1e-6 for a, b in zip(stretch_after, stretch_before))
    assert max(after["per_frame"]["penetration"]) == 0.0
    settings = pb4u_cpp.load_scene_text(f'[garment]\nmesh = "{small_garment}"\n[simulation]\n'
                                        'extra_sweeps_after_filter = false\n', tmp_path / "after.toml")
    assert not settings.extra_sweeps_after_filter and pb4u_cpp.RunSettings().extra_sweeps_after_filter
