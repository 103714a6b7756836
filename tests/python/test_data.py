"""Data sets: deterministic from a seed, HDF5, bodies rebuilt exactly from stored skinning."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

import pb4u
import pb4u_cpp
from pb4u.data import BuildConfig, Dataset, build


def tiny(kind: str, seed: int, **extra) -> BuildConfig:
    return BuildConfig(kind=kind, seed=seed, train_triangles=800, motions_per_kind=1, garment_types=("tshirt",),
                       levels={1: 800, 2: 1600}, max_frames=4, **extra)


def test_training_set_is_deterministic(tmp_path):
    a = build(tiny("train", 3), tmp_path / "a.h5")
    build(tiny("train", 3), tmp_path / "b.h5")
    build(tiny("train", 4), tmp_path / "c.h5")
    assert a["motions"] == 6 and a["garments"] == 1 and a["samples"] == 6
    with h5py.File(tmp_path / "a.h5") as x, h5py.File(tmp_path / "b.h5") as y, h5py.File(tmp_path / "c.h5") as z:
        for name in ("garments/tshirt/lv0/vertices", "motions/mannequin_walk_0/skinning"):
            np.testing.assert_array_equal(x[name][:], y[name][:])
        assert not np.array_equal(x["motions/mannequin_walk_0/skinning"][:], z["motions/mannequin_walk_0/skinning"][:])
        assert list(x["garments"]["tshirt"]) == ["lv0"]  # one level only


def test_stored_skinning_rebuilds_the_body(tmp_path):
    build(tiny("train", 0), tmp_path / "t.h5")
    with Dataset(tmp_path / "t.h5") as data:
        frames = data.body_frames("mannequin_squat_0")
    body = pb4u_cpp.load_skinned_body(pb4u.asset_path("body.glb"))
    params = pb4u_cpp.random_motion_params("squat", 30)  # seed = 10·kind index + motion index
    motion = pb4u_cpp.SkeletalMotion(body, pb4u_cpp.procedural_motion(body, params))
    for t in range(4):
        np.testing.assert_allclose(frames[t], motion.positions(t / 30.0), atol=1e-5)


def test_evaluation_set_has_every_level_and_makehuman(tmp_path, shared_data):
    summary = build(tiny("eval", 0, makehuman=shared_data / "makehuman"), tmp_path / "e.h5")
    assert summary["bodies"] == ["makehuman_female", "makehuman_male", "mannequin"]
    with Dataset(tmp_path / "e.h5") as data:
        garments = {g for g, _ in data.samples}
        assert {"tshirt/lv1", "tshirt/lv2", "makehuman/female_tshirt/lv2", "makehuman/male_pants/lv1"} <= garments
        v, f, attrs = data.garment("makehuman/female_tshirt/lv2")
        assert attrs["body"] == "makehuman_female" and attrs["triangles"] == pytest.approx(1600, rel=0.05)
        frames = data.body_frames("makehuman_female_walk")
        assert frames.shape[1] == 13868 and np.isfinite(frames).all()
