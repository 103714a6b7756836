"""Scene files and materials through pb4u_cpp."""
from __future__ import annotations

import shutil

import pytest

import pb4u
import pb4u_cpp


def test_example_scene():
    scene = pb4u_cpp.load_scene(pb4u.asset_path("scene.toml"))
    assert scene.frames == 200 and scene.fps == 30
    assert scene.garment_file.path.name == "shirt.obj"
    assert scene.body_file.motion == "skeleton" and scene.body_file.loop
    assert [p.name for p in scene.outputs] == ["shirt.pc2"]
    assert list(scene.gravity) == pytest.approx([0, -9.81, 0])


@pytest.mark.parametrize("extra, phrase", [
    ("[garment.colour]\nred = 1\n", "Unknown key 'garment.colour'"),
    ("[simulation]\nfps = \"fast\"\n", "'simulation.fps'"),
    ("[environment]\nfriction = -1\n", "'environment.friction'"),
    ("[body]\nmesh = \"missing.obj\"\n", "'body.mesh'"),
])
def test_bad_scene_names_the_key(tmp_path, extra, phrase):
    shutil.copy(pb4u.asset_path("shirt.obj"), tmp_path / "shirt.obj")
    path = tmp_path / "scene.toml"
    path.write_text("[garment]\nmesh = \"shirt.obj\"\n" + extra)
    with pytest.raises(pb4u_cpp.Error, match=phrase) as info:
        pb4u_cpp.load_scene(path)
    assert str(path) in str(info.value)


def test_materials():
    assert set(pb4u_cpp.material_presets()) == {"cotton", "silk", "denim", "leather"}
    m = pb4u_cpp.parse_material("silk,density=0.1")
    assert m.density == pytest.approx(0.1) and m.mu == pytest.approx(16500)


def test_pins_on_loops():
    shirt = pb4u_cpp.load_mesh(pb4u.asset_path("shirt.obj"))
    topo = pb4u_cpp.build_topology(shirt)
    neck = pb4u_cpp.pins_on_loop(topo, shirt.vertices, "highest")
    hem = pb4u_cpp.pins_on_loop(topo, shirt.vertices, "lowest")
    assert shirt.vertices[neck, 1].min() > shirt.vertices[hem, 1].max()


def test_run_simulation_is_the_cli_run(tmp_path, sim_binary):
    """pb4u_cpp.run_simulation runs the one description of a run as pb4u_sim does: the same file, bit for bit."""
    import subprocess

    import numpy as np

    shutil.copy(pb4u.asset_path("shirt.obj"), tmp_path / "shirt.obj")
    text = "[garment]\nmesh = \"shirt.obj\"\n[simulation]\nframes = 2\nrefine = 0\n"
    (tmp_path / "scene.toml").write_text(text)
    settings = pb4u_cpp.load_scene_text(text, tmp_path / "scene.toml")
    settings.outputs = [tmp_path / "bound.pc2"]
    settings.stats_json = tmp_path / "bound.json"
    seen = []
    stats = pb4u_cpp.run_simulation(settings, pb4u.asset_path("pb4u_default.h5"),
                                    progress=lambda frame, frames, ms, stretch: seen.append(frame))
    assert seen == [1, 2]
    assert stats["frames"] == 2 and (tmp_path / "bound.json").exists()
    subprocess.run([str(sim_binary), "--scene", str(tmp_path / "scene.toml"), "--out",
                    str(tmp_path / "cli.pc2"), "--quiet"], check=True)
    a = pb4u_cpp.read_pc2(tmp_path / "bound.pc2")[0]
    b = pb4u_cpp.read_pc2(tmp_path / "cli.pc2")[0]
    assert a.shape[0] == 3 and np.array_equal(a, b)

    # a progress callback that returns False stops the run after that frame
    settings.outputs, settings.stats_json, settings.frames = [], "", 20
    stats = pb4u_cpp.run_simulation(settings, pb4u.asset_path("pb4u_default.h5"),
                                    progress=lambda frame, *rest: frame < 3)
    assert stats["frames"] == 3
    settings.weights_file = tmp_path / "missing.h5"
    with pytest.raises(pb4u_cpp.Error, match="missing.h5"):
        pb4u_cpp.run_simulation(settings)
