"""pb4u_sim: outputs that open (PC2, OBJ sequence, HDF5, stats JSON), only the effects a scene calls
for, Ctrl-C, and one line on stderr with a non-zero exit for bad input, leaving no file behind."""
from __future__ import annotations

import json
import signal
import struct
import subprocess
import time

import h5py
import numpy as np
import pytest

import pb4u_cpp

STATS_KEYS = {"frames", "vertices", "triangles", "K", "ms_per_frame", "stage_ms", "energy", "penetration_max",
              "stretch_max", "nonfinite_frames", "effects", "solver"}


def run(binary, *args, timeout=300):
    return subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True, timeout=timeout)


def sim(sim_binary, root, garment, tmp_path, *extra, body=True, frames=6):
    args = ["--garment", garment, "--frames", frames, "--threads", 2, "--stats-json", tmp_path / "stats.json"]
    if body:
        args += ["--body", root / "assets" / "body.obj"]
    result = run(sim_binary, *args, *extra)
    assert result.returncode == 0, result.stderr
    return json.loads((tmp_path / "stats.json").read_text()), result


def read_pc2(path):
    data = path.read_bytes()
    magic, version, points, start, rate, samples = struct.unpack("<12siiffi", data[:32])
    frames = np.frombuffer(data[32:], np.float32).reshape(samples, points, 3)
    return magic, version, points, samples, frames


def test_pc2_output_with_first_frame_obj(sim_binary, root, small_garment, tmp_path):
    stats, result = sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "shirt.pc2", frames=8)
    magic, version, points, samples, frames = read_pc2(tmp_path / "shirt.pc2")
    assert magic == b"POINTCACHE2\0" and version == 1
    assert samples == 9 and points == stats["vertices"]          # the start and 8 frames
    assert np.isfinite(frames).all()
    first = pb4u_cpp.load_mesh(str(tmp_path / "shirt.obj"))
    assert first.num_vertices == points
    assert set(stats) >= STATS_KEYS and stats["frames"] == 8 and stats["solver"] == "gnn"
    assert "wrote" in result.stderr and str(tmp_path / "shirt.pc2") in result.stderr


def test_obj_sequence_and_folder(sim_binary, root, small_garment, tmp_path):
    sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "seq" / "frame_####.obj", frames=3)
    files = sorted((tmp_path / "seq").glob("frame_*.obj"))
    assert [f.name for f in files] == [f"frame_{i:04d}.obj" for i in range(4)]
    sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "folder", frames=2)
    assert len(list((tmp_path / "folder").glob("*.obj"))) == 3
    frames = pb4u_cpp.read_obj_sequence(str(tmp_path / "folder"))
    assert len(frames) == 3


def test_h5_output(sim_binary, root, small_garment, tmp_path):
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "run.h5", "--wind", "1,0,0", frames=5)
    with h5py.File(tmp_path / "run.h5") as h5:
        assert h5["garment/positions"].shape == (6, stats["vertices"], 3)
        assert h5["garment/positions"].dtype == np.float32
        assert h5["garment/faces"].shape == (stats["triangles"], 3)
        assert h5["body/positions"].shape[0] == 6 and "faces" in h5["body"]
        for term in ("stretching", "bending", "gravity", "inertia", "collision", "friction"):
            assert h5[f"energy/{term}"].shape == (5,)
        assert {"features", "contact", "encoders", "propagation", "mgn", "decoder"} <= set(h5["timing"])
        assert h5.attrs["fps"] == 30 and h5.attrs["K"] == stats["K"]
        assert h5.attrs["weights"] == "pb4u_default.h5" and h5.attrs["version"]
    assert set(stats["effects"]) == {"gravity", "wind", "collision", "friction"}


def test_absent_effects_cost_nothing_and_leave_no_trace(sim_binary, root, small_garment, tmp_path):
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "free.h5", body=False, frames=3)
    assert stats["effects"] == ["gravity"]
    assert "contact" not in stats["stage_ms"] and "pins" not in stats["stage_ms"] and "body" not in stats["stage_ms"]
    assert set(stats["energy"]) == {"stretching", "bending", "gravity", "inertia", "total"}
    with h5py.File(tmp_path / "free.h5") as h5:
        assert "body" not in h5 and "collision" not in h5["energy"] and "friction" not in h5["energy"]
    # a still body builds its index once: no per-frame body stage
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, frames=3)
    assert "contact" in stats["stage_ms"] and "body" not in stats["stage_ms"]
    # friction 0 removes the friction term
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, "--friction", "0", frames=3)
    assert "friction" not in stats["energy"] and "friction" not in stats["effects"]


def test_switched_off_effect_equals_scene_without_it(sim_binary, root, small_garment, tmp_path):
    sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "a.pc2", frames=4)
    sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "b.pc2", "--wind", "0,0,0", frames=4)
    np.testing.assert_array_equal(read_pc2(tmp_path / "a.pc2")[4], read_pc2(tmp_path / "b.pc2")[4])
    # gravity switched off in a scene file: the same as the flag
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[garment]\nmesh = "{small_garment}"\n[environment]\ngravity = [0, 0, 0]\n'
                     f'[simulation]\nframes = 3\n')
    assert run(sim_binary, "--scene", scene, "--out", tmp_path / "c.pc2", "--quiet").returncode == 0
    sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "d.pc2", "--gravity", "0,0,0", body=False,
        frames=3)
    np.testing.assert_array_equal(read_pc2(tmp_path / "c.pc2")[4], read_pc2(tmp_path / "d.pc2")[4])


def test_pins_hold_and_run_only_when_asked(sim_binary, root, small_garment, tmp_path):
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, "--pin", "box=-1,1.35,-1,1,2,1", "--out",
                   tmp_path / "p.pc2", body=False, frames=4)
    assert "pins" in stats["effects"] and "pins" in stats["stage_ms"]
    frames = read_pc2(tmp_path / "p.pc2")[4]
    top = frames[0][:, 1] >= 1.35
    assert top.any()
    np.testing.assert_array_equal(frames[-1][top], frames[0][top])
    assert frames[-1][~top][:, 1].mean() < frames[0][~top][:, 1].mean()   # the rest falls


def test_interrupt_keeps_a_valid_output(sim_binary, root, small_garment, tmp_path):
    out = tmp_path / "long.pc2"
    proc = subprocess.Popen([str(sim_binary), "--garment", str(small_garment), "--frames", "100000", "--out", str(out),
                             "--threads", "2", "--max-stretch", "0", "--max-speed", "0", "--drift-frames", "0"], stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    magic, _, points, samples, frames = read_pc2(out)
    assert magic == b"POINTCACHE2\0" and 1 < samples < 100001 and frames.shape[0] == samples
    assert "interrupted" in err


def one_error_line(result):
    lines = result.stderr.strip().splitlines()
    assert result.returncode != 0
    assert len(lines) == 1 and lines[0].startswith("pb4u_sim: error: "), result.stderr
    return lines[0]


def test_bad_input_one_line_no_output(sim_binary, root, small_garment, tmp_path):
    body = root / "assets" / "body.obj"
    out = tmp_path / "out.pc2"
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    weights = tmp_path / "other.h5"
    with h5py.File(weights, "w") as h5:
        h5["x"] = np.zeros(3)
    mesh = pb4u_cpp.load_mesh(str(small_garment))
    in_cm = tmp_path / "shirt_cm.obj"
    pb4u_cpp.save_obj(str(in_cm), np.asarray(mesh.vertices * 100, np.float32), np.asarray(mesh.faces, np.int32))
    nonfinite = tmp_path / "nan.obj"
    nonfinite.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    cases = {
        "non-finite": ["--garment", nonfinite],
        "missing": ["--garment", tmp_path / "missing.obj"],
        "unreadable": ["--garment", bad],
        "format": ["--garment", tmp_path / "x.unknown"],
        "output format": ["--garment", small_garment, "--stats-json", tmp_path / "out.abc"],
        "units": ["--garment", in_cm, "--body", body],
        "weights": ["--garment", small_garment, "--weights", weights],
        "pin": ["--garment", small_garment, "--pin", "sideways"],
    }
    for name, args in cases.items():
        target = tmp_path / "out.abc" if name == "output format" else out
        line = one_error_line(run(sim_binary, *args, "--frames", 2, "--out", target))
        if name == "units":
            assert "units" in line
        assert not out.exists() and not (tmp_path / "out.abc").exists(), name
        assert not list(tmp_path.glob("*.tmp*")), name


def test_usage(sim_binary):
    assert "--garment" in run(sim_binary, "--help").stdout
    assert run(sim_binary, "--version").stdout.strip() != ""
    line = one_error_line(run(sim_binary))
    assert "--garment" in line


def test_makehuman_pair(sim_binary, shared_data, tmp_path):
    result = run(sim_binary, "--garment", shared_data / "makehuman" / "female_tshirt.obj",
                 "--body", shared_data / "makehuman" / "female_body_generic.obj", "--frames", 3, "--threads", 2,
                 "--stats-json", tmp_path / "s.json")
    assert result.returncode == 0, result.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["vertices"] == 1311 and stats["triangles"] == 2524


def test_preview_draws_a_run(sim_binary, root, small_garment, tmp_path):
    from PIL import Image

    from pb4u import preview
    sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "run.h5", frames=4)
    assert preview.main(["--run", str(tmp_path / "run.h5"), "--frames", "0,4", "--out", str(tmp_path / "p.png"),
                         "--gif", str(tmp_path / "r.gif")]) == 0
    png = Image.open(tmp_path / "p.png")
    assert png.size[0] > png.size[1] > 100          # two panels side by side
    pixels = np.asarray(png.convert("RGB"), float)
    assert (np.abs(pixels - [64, 115, 204]).sum(-1) < 60).mean() > 0.01   # the garment's blue is drawn
    gif = Image.open(tmp_path / "r.gif")
    assert gif.n_frames == 5
    # a PC2 cache draws too, with the OBJ written beside it
    sim(sim_binary, root, small_garment, tmp_path, "--out", tmp_path / "c.pc2", frames=2)
    assert preview.main(["--run", str(tmp_path / "c.pc2"), "--frames", "2", "--out", str(tmp_path / "c.png")]) == 0
    assert preview.main(["--run", str(tmp_path / "c.pc2"), "--frames", "9", "--out", str(tmp_path / "x.png")]) == 1
    assert not (tmp_path / "x.png").exists()


def test_body_motion_from_a_point_cache_and_the_file_animation(sim_binary, root, small_garment, tmp_path):
    body = pb4u_cpp.load_mesh(str(root / "assets" / "body.obj"))
    frames = np.stack([np.asarray(body.vertices) + np.array([0.0, 0.0, 0.004 * t], np.float32) for t in range(10)])
    pb4u_cpp.write_pc2(str(tmp_path / "body.pc2"), np.ascontiguousarray(frames, np.float32), 0.0, 1.0)
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, "--body-motion", tmp_path / "body.pc2", "--out",
                   tmp_path / "moving.h5", frames=6)
    assert "body" in stats["stage_ms"]            # a moving body refits its index every frame
    with h5py.File(tmp_path / "moving.h5") as h5:
        moved = h5["body/positions"][6] - h5["body/positions"][0]
    np.testing.assert_allclose(moved[:, 2], 0.024, atol=1e-5)
    # the body file's own skeleton animation
    result = run(sim_binary, "--garment", small_garment, "--body", root / "assets" / "body.glb", "--body-motion",
                 "skeleton", "--frames", 3, "--quiet", "--out", tmp_path / "walk.pc2")
    assert result.returncode == 0, result.stderr
    assert read_pc2(tmp_path / "walk.pc2")[3] == 4


def test_newton_solver_runs_the_same_scene(sim_binary, root, small_garment, tmp_path):
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, "--solver", "newton", "--newton-iters", 8, frames=2)
    assert stats["solver"] == "newton" and stats["newton_iterations"]["max"] <= 8
    assert "newton" in stats["stage_ms"] and "propagation" not in stats["stage_ms"]
    assert stats["stretch_max"] < 1.5 and stats["penetration_max"] < 0.01


@pytest.mark.parametrize("flags, words", [
    (["--frames", "-3"], "--frames: must be a positive whole number, not -3"),
    (["--frames", "0"], "--frames: must be a positive whole number, not 0"),
    (["--frames", "2.5"], "--frames: must be a positive whole number"),
    (["--fps", "-1"], "--fps: must be a positive number"),
    (["--friction", "-0.1"], "--friction: must be a number, 0 or more"),
    (["--refine", "-1"], "--refine: must be a whole number, 0 or more"),
])
def test_range_errors_say_what_is_expected_in_words(sim_binary, small_garment, tmp_path, flags, words):
    result = run(sim_binary, "--garment", small_garment, "--out", tmp_path / "o.pc2", *flags)
    line = one_error_line(result)
    assert words in line
    assert len(line) < 120 and "1797693" not in line
    assert not (tmp_path / "o.pc2").exists()


def test_statistics_are_measured_only_when_an_output_asks(sim_binary, root, small_garment, tmp_path):
    body = root / "assets" / "body.obj"
    plain = run(sim_binary, "--garment", small_garment, "--body", body, "--frames", 3, "--out", tmp_path / "a.pc2")
    assert plain.returncode == 0, plain.stderr
    assert "not measured" in plain.stderr and "penetration max" not in plain.stderr
    asked = run(sim_binary, "--garment", small_garment, "--body", body, "--frames", 3, "--out", tmp_path / "b.pc2",
                "--measure")
    assert asked.returncode == 0 and "penetration max" in asked.stderr
    # the same frames either way
    np.testing.assert_array_equal(read_pc2(tmp_path / "a.pc2")[4], read_pc2(tmp_path / "b.pc2")[4])
    stats, _ = sim(sim_binary, root, small_garment, tmp_path, frames=3)
    assert stats["measured"] is True and "energy" in stats["stage_ms"]
    with_h5 = run(sim_binary, "--garment", small_garment, "--body", body, "--frames", 3, "--out", tmp_path / "c.h5")
    assert with_h5.returncode == 0 and "penetration max" in with_h5.stderr
    with h5py.File(tmp_path / "c.h5") as f:
        assert f["energy/stretching"].shape == (3,) and f["penetration"].shape == (3,)
        assert f["garment/positions"].shape[0] == 4
        assert f["garment/positions"].chunks[0] == 1   # one frame a chunk: written as simulated


def test_a_diverged_run_leaves_no_output_and_no_temporary_file(sim_binary, small_garment, tmp_path):
    result = run(sim_binary, "--garment", small_garment, "--frames", 20, "--max-stretch", "1.0000001",
                 "--out", tmp_path / "x.pc2", "--out", tmp_path / "x.h5", "--out", tmp_path / "seq")
    assert "diverged" in one_error_line(result)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]
    assert list((tmp_path / "seq").iterdir()) == []
