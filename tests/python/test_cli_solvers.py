"""pb4u_sim's solvers: --refine N (block descent after each network step), --solver vbd with
--vbd-iters, the same from a scene file ([simulation] solver, refine, vbd_iterations), and one line
on stderr with exit code 1 for combinations that make no sense."""
from __future__ import annotations

import json
import subprocess

import h5py
import numpy as np
import pytest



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


def test_refine_zero_is_the_network_alone(sim_binary, root, small_garment, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    plain, x_plain = simulate(sim_binary, root, small_garment, tmp_path / "a")
    zero, x_zero = simulate(sim_binary, root, small_garment, tmp_path / "b", "--refine", 0)
    assert np.array_equal(x_plain, x_zero)
    assert plain["solver"] == zero["solver"] == "gnn" and "refine" not in zero and "vbd" not in zero["stage_ms"]


def test_refine_lowers_the_networks_energy(sim_binary, root, small_garment, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    plain, x_plain = simulate(sim_binary, root, small_garment, tmp_path / "a")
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


def test_scene_file_chooses_the_solver(sim_binary, root, small_garment, tmp_path):
    body = root / "assets" / "body.obj"
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[simulation]\nframes = 2\nsolver = "vbd"\nvbd_iterations = 4\n'
                     f'[garment]\nmesh = "{small_garment}"\n[body]\nmesh = "{body}"\n')
    result = run(sim_binary, "--scene", scene, "--threads", 1, "--stats-json", tmp_path / "s.json")
    assert result.returncode == 0, result.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["solver"] == "vbd" and stats["vbd_iterations"] == 4 and stats["frames"] == 2
    scene.write_text(f'[simulation]\nframes = 2\nrefine = 3\n[garment]\nmesh = "{small_garment}"\n'
                     f'[body]\nmesh = "{body}"\n')
    result = run(sim_binary, "--scene", scene, "--threads", 1, "--stats-json", tmp_path / "s.json")
    assert result.returncode == 0, result.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["solver"] == "gnn" and stats["refine"] == 3
    # a flag overrides the file: --refine 0 turns the file's refinement off
    result = run(sim_binary, "--scene", scene, "--threads", 1, "--refine", 0, "--stats-json", tmp_path / "s.json")
    assert result.returncode == 0, result.stderr
    assert "refine" not in json.loads((tmp_path / "s.json").read_text())


@pytest.mark.parametrize("scene_lines, needle", [
    ('solver = "vdb"', "solver"),
    ("refine = -1", "refine"),
    ('solver = "newton"\nrefine = 2', "refine"),
    ("vbd_iterations = 0", "vbd_iterations"),
])
def test_bad_scene_solver_keys(sim_binary, small_garment, tmp_path, scene_lines, needle):
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[simulation]\nframes = 2\n{scene_lines}\n[garment]\nmesh = "{small_garment}"\n')
    result = run(sim_binary, "--scene", scene)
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
