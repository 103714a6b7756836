"""Scene files and materials through pb4u_cpp."""
from __future__ import annotations

import shutil

import pytest

import pb4u
import pb4u_cpp


def test_example_scene():
    scene = pb4u_cpp.load_scene(pb4u.asset_path("scene.toml"))
    assert scene.frames == 200 and scene.fps == 30
    assert scene.garments[0].mesh.name == "shirt.obj"
    assert scene.body.motion == "skeleton" and scene.body.loop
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
