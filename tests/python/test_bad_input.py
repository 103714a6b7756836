"""Bad input gets a clear error, never a crash, and leaves no output behind: truncated and corrupt
weight files (C++ and torch readers), weights of another architecture or a newer format version,
scene files with unknown keys, wrong types or missing files, empty meshes, a garment 100× larger
than its body, and arrays of the wrong dtype, shape or layout through pb4u_cpp."""
from __future__ import annotations

import re
import subprocess
import sys

import h5py
import numpy as np
import pytest

import pb4u_cpp
from pb4u._paths import asset_path
from pb4u.weights import WeightFileError, load_weights as load_weights_torch, seal


def run(binary, *args):
    return subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True, timeout=300)


def assert_one_line_no_output(result, folder, phrase=None):
    assert result.returncode not in (0, -11, -6, 134, 139), result   # an error, not success or a crash
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pb4u_sim: error: "), result.stderr
    if phrase:
        assert phrase in lines[0], lines[0]
    left = [p.name for p in folder.iterdir() if p.suffix in (".h5", ".pc2", ".json", ".obj") and p.stem.startswith("out")]
    assert not left and not list(folder.glob("*.tmp*")), left


@pytest.fixture(scope="module")
def weights_bytes():
    return asset_path("pb4u_default.h5").read_bytes()


def test_truncated_weights_are_refused_by_both_readers(tmp_path, weights_bytes):
    for share in (0.0, 0.01, 0.1, 0.5, 0.9, 0.999):
        path = tmp_path / f"cut_{share}.h5"
        path.write_bytes(weights_bytes[: int(len(weights_bytes) * share)])
        with pytest.raises(pb4u_cpp.Error, match=r"weight file|HDF5|truncated|corrupt|lacks|Cannot"):
            pb4u_cpp.load_weights(path)
        with pytest.raises(WeightFileError):
            load_weights_torch(path)


def test_corrupt_weights_never_crash(tmp_path, weights_bytes):
    """Bytes overwritten at 60 places across the file: each copy is refused with a sentence or, where
    the damage missed everything the readers use, loads; the C++ and torch readers agree on every
    copy (each tensor carries a Fletcher-32 checksum, so damaged weights are never loaded). The C++
    reader runs in a child process, so that a crash shows as a failure here instead of ending the
    test session."""
    rng = np.random.default_rng(7)
    paths = []
    for i, at in enumerate(np.linspace(0, len(weights_bytes) - 64, 60).astype(int)):
        data = bytearray(weights_bytes)
        data[at:at + 16] = rng.integers(0, 256, 16, dtype=np.uint8).tobytes()
        path = tmp_path / f"corrupt_{i}.h5"
        path.write_bytes(bytes(data))
        paths.append(str(path))
    child = (
        "import sys, pb4u_cpp\n"
        "for p in sys.argv[1:]:\n"
        "    try:\n"
        "        pb4u_cpp.load_weights(p)\n"
        "        print('ok')\n"
        "    except pb4u_cpp.Error as e:\n"
        "        assert str(e).strip(), p\n"
        "        print('refused')\n"
    )
    p = subprocess.run([sys.executable, "-c", child, *paths], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    cpp = p.stdout.split()
    torch_side = []
    for path in paths:
        try:
            load_weights_torch(path)
            torch_side.append("ok")
        except WeightFileError as e:
            assert str(e).strip()
            torch_side.append("refused")
    assert len(cpp) == 60 and cpp == torch_side
    assert cpp.count("refused") > 20


def test_damaged_files_are_refused_by_their_seal_and_tensors_by_their_checksums(tmp_path, weights_bytes):
    """One flipped bit inside a tensor's values: the file's seal (CRC-32 over everything after the
    user block) refuses it before HDF5 reads anything; with the seal wiped the file is refused as
    unsealed; sealed again over the damage, the tensor's own Fletcher-32 checksum still refuses it.
    A flipped bit in the seal's padding changes nothing."""
    import h5py as h5
    assert weights_bytes.startswith(b"pb4u-sealed-weights crc32 ")
    with h5.File(asset_path("pb4u_default.h5"), "r") as f:
        offset = f["tensors/decoder.0.weight"].id.get_chunk_info(0).byte_offset
    data = bytearray(weights_bytes)
    data[offset + 8] ^= 0x01
    path = tmp_path / "bit.h5"
    path.write_bytes(bytes(data))
    with pytest.raises(pb4u_cpp.Error, match="checksum does not match its seal"):
        pb4u_cpp.load_weights(path)
    with pytest.raises(WeightFileError, match="checksum does not match its seal"):
        load_weights_torch(path)
    data[:512] = bytes(512)   # the seal wiped
    path.write_bytes(bytes(data))
    with pytest.raises(pb4u_cpp.Error, match="has no pb4u seal"):
        pb4u_cpp.load_weights(path)
    with pytest.raises(WeightFileError, match="has no pb4u seal"):
        load_weights_torch(path)
    seal(path)   # sealed over the damage: HDF5 reads the file, the tensor's checksum fails
    with pytest.raises(pb4u_cpp.Error, match="decoder.0.weight.*truncated or corrupt"):
        pb4u_cpp.load_weights(path)
    with pytest.raises(WeightFileError, match="decoder.0.weight"):
        load_weights_torch(path)
    data = bytearray(weights_bytes)
    data[400] ^= 0xFF   # the seal's padding
    path.write_bytes(bytes(data))
    pb4u_cpp.load_weights(path)
    load_weights_torch(path)


@pytest.mark.parametrize("name", ["fuzz_hdf5_crash_a.h5", "fuzz_hdf5_crash_b.h5", "fuzz_hdf5_oom.h5"])
def test_unsealed_files_never_reach_hdf5(root, tmp_path, name, sim_binary):
    """Inputs of tools/fuzz.sh on which libhdf5 1.10.8 itself overflowed a buffer or asked for
    exabytes: they carry no seal, so both readers and the CLI refuse them before HDF5 parses them."""
    path = root / "tests" / "data" / name
    with pytest.raises(pb4u_cpp.Error, match="has no pb4u seal"):
        pb4u_cpp.load_weights(path)
    with pytest.raises(WeightFileError, match="has no pb4u seal"):
        load_weights_torch(path)
    assert_one_line_no_output(run(sim_binary, "--garment", asset_path("shirt.obj"), "--weights", path,
                                  "--frames", 2, "--out", tmp_path / "out.h5"), tmp_path, "has no pb4u seal")


def test_seal_command_seals_a_file_written_without_one(tmp_path, weights_bytes):
    """`python -m pb4u.weights seal FILE` gives an unsealed HDF5 file (no user block) a seal;
    both readers then load it with the same values."""
    path = tmp_path / "plain.h5"
    path.write_bytes(weights_bytes[512:])   # the HDF5 content alone, as h5py would write it
    with pytest.raises(pb4u_cpp.Error, match="has no pb4u seal"):
        pb4u_cpp.load_weights(path)
    done = subprocess.run([sys.executable, "-m", "pb4u.weights", "seal", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert path.read_bytes() == weights_bytes
    assert load_weights_torch(path)[0] is not None
    pb4u_cpp.load_weights(path)
    text = tmp_path / "text.h5"
    text.write_text("not hdf5")
    done = subprocess.run([sys.executable, "-m", "pb4u.weights", "seal", str(text)], capture_output=True, text=True)
    assert done.returncode == 1 and "is not an HDF5 file" in done.stderr and done.stderr.count("\n") == 1


@pytest.mark.parametrize("name, phrase", [
    ("fuzz_weights_vlen_length.h5", "Cannot read the attribute"),      # HDF5 allocates 1.6 GB, then fails
    ("fuzz_weights_huge_count.h5", "not a whole number in range"),     # was undefined behaviour (double → int)
    ("fuzz_weights_huge_shape.h5", "the model needs (12,)"),           # was a 10^16-float allocation
])
def test_weight_files_found_by_fuzzing_are_refused(root, name, phrase):
    """Inputs of tools/fuzz.sh that reached pb4u's own reader code: each is now a sentence."""
    with pytest.raises(pb4u_cpp.Error, match=re.escape(phrase)):
        pb4u_cpp.load_weights(root / "tests" / "data" / name)


def test_other_architecture_and_newer_version_through_the_cli(sim_binary, tmp_path, weights_bytes):
    garment = asset_path("shirt.obj")
    for name, attr, value, phrase in (("hood", "architecture", "hood-gnn", "holds a 'hood-gnn' model"),
                                      ("newer", "format_version", 99, "version 99")):
        path = tmp_path / f"{name}.h5"
        path.write_bytes(weights_bytes)
        with h5py.File(path, "a") as h5:
            h5.attrs[attr] = value
        seal(path)  # an edited file needs a new seal
        with pytest.raises(pb4u_cpp.Error, match=phrase):
            pb4u_cpp.load_weights(path)
        assert_one_line_no_output(run(sim_binary, "--garment", garment, "--weights", path, "--frames", 2,
                                      "--out", tmp_path / "out.h5"), tmp_path, phrase)


@pytest.mark.parametrize("text, phrase", [
    ("[garment]\nmesh = \"shirt.obj\"\nshape = \"round\"\n", "Unknown key 'garment.shape'"),
    ("[garment]\nmesh = \"shirt.obj\"\n[simulation]\nframes = \"many\"\n", "'simulation.frames'"),
    ("[garment]\nmesh = 3\n", "'garment.mesh'"),
    ("[garment]\nmesh = \"nowhere.obj\"\n", "nowhere.obj"),
    ("[garment]\nmesh = \"shirt.obj\"\n[body]\nmesh = \"nobody.obj\"\n", "nobody.obj"),
    ("[garment\nmesh = \"shirt.obj\"\n", "scene.toml"),
])
def test_bad_scene_files_through_the_cli(sim_binary, tmp_path, text, phrase):
    (tmp_path / "shirt.obj").write_bytes(asset_path("shirt.obj").read_bytes())
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    assert_one_line_no_output(run(sim_binary, "--scene", scene, "--frames", 2, "--out", tmp_path / "out.pc2"),
                              tmp_path, phrase)


def test_empty_meshes(sim_binary, tmp_path):
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    points = tmp_path / "points.obj"
    points.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    for mesh in (empty, points):
        with pytest.raises(pb4u_cpp.Error):
            pb4u_cpp.load_mesh(str(mesh))
        assert_one_line_no_output(run(sim_binary, "--garment", mesh, "--frames", 2, "--out", tmp_path / "out.h5"),
                                  tmp_path)
        assert_one_line_no_output(run(sim_binary, "--garment", asset_path("shirt.obj"), "--body", mesh, "--frames", 2,
                                      "--out", tmp_path / "out.h5"), tmp_path)
    with pytest.raises(pb4u_cpp.Error, match="no vertices"):
        pb4u_cpp.Simulator(str(asset_path("pb4u_default.h5")), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))


def test_garment_a_hundred_times_larger_than_its_body(sim_binary, tmp_path):
    mesh = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    big = tmp_path / "big.obj"
    pb4u_cpp.save_obj(str(big), np.asarray(mesh.vertices * 100, np.float32), np.asarray(mesh.faces, np.int32))
    assert_one_line_no_output(run(sim_binary, "--garment", big, "--body", asset_path("body.obj"), "--frames", 2,
                                  "--out", tmp_path / "out.h5"), tmp_path, "units")


def test_arrays_of_the_wrong_dtype_shape_or_layout():
    mesh = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    rest = np.ascontiguousarray(mesh.vertices, np.float32)
    faces = np.asarray(mesh.faces, np.int32)
    weights = str(asset_path("pb4u_default.h5"))
    with pytest.raises((ValueError, pb4u_cpp.Error), match="faces"):
        pb4u_cpp.Simulator(weights, rest, faces[:, :2])
    with pytest.raises((ValueError, pb4u_cpp.Error), match="rest"):
        pb4u_cpp.Simulator(weights, rest[:, :2], faces)
    sim = pb4u_cpp.Simulator(weights, rest, faces)
    with pytest.raises(ValueError, match=r"x_t must be float32"):
        sim.step(rest.astype(np.float64), rest)
    with pytest.raises(ValueError, match=r"shape"):
        sim.step(rest[:-1], rest)
    with pytest.raises(ValueError, match="not C-contiguous"):
        sim.step(rest, np.asfortranarray(rest))
    with pytest.raises(ValueError, match="writeable"):
        out = np.empty_like(rest)
        out.flags.writeable = False
        sim.step(rest, rest, out=out)
    with pytest.raises((ValueError, pb4u_cpp.Error)):
        pb4u_cpp.BodyQuery(rest, faces.astype(np.float32) + 0.5)
    with pytest.raises((ValueError, pb4u_cpp.Error)):
        pb4u_cpp.Simulator(weights, rest, faces + len(rest))   # indices past the vertices
    bad = rest.copy()
    bad[3, 1] = np.nan
    with pytest.raises((ValueError, pb4u_cpp.Error), match="NaN|finite"):
        pb4u_cpp.Simulator(weights, bad, faces)
