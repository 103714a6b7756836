"""Catalogues and batch runs on a local 2-worker Ray (pb4u.catalog, pb4u.batch), and USD out."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="ray is not installed (tools/requirements.txt)")
h5py = pytest.importorskip("h5py")

import pb4u_cpp  # noqa: E402
from pb4u.batch import run_batch, start_ray  # noqa: E402
from pb4u.catalog import Catalog, CatalogError  # noqa: E402


def sheet(path: Path, n: int, size: float, height: float = 1.0) -> Path:
    """An n×n-vertex square sheet `size` metres wide at `height`."""
    u = np.linspace(-size / 2, size / 2, n, dtype=np.float32)
    x, z = np.meshgrid(u, u)
    v = np.stack([x.ravel(), np.full(n * n, height, np.float32), z.ravel()], 1)
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            f += [[a, a + n, a + 1], [a + 1, a + n, a + n + 1]]
    pb4u_cpp.save_obj(path, v, np.asarray(f, np.int32))
    return path


@pytest.fixture(scope="module")
def local_ray():
    start_ray(workers=2)
    yield
    ray.shutdown()


@pytest.fixture()
def catalog(tmp_path):
    (tmp_path / "sheets").mkdir()
    for i in range(7):
        sheet(tmp_path / "sheets" / f"sheet{i}.obj", 6 + i, 0.3 + 0.02 * i)
    (tmp_path / "bad.obj").write_text("this is not a mesh\n")
    path = tmp_path / "catalog.toml"
    path.write_text('[grid]\n"garment.mesh" = ["sheets/*.obj"]\n"simulation.frames" = [3]\n'
                    '"simulation.refine" = [0]\n\n[[run]]\nname = "broken"\n"garment.mesh" = "bad.obj"\n')
    return path


def mtimes(folder: Path) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir() if p.suffix in (".h5", ".json")}


def test_batch_runs_resumes_and_matches_pb4u_sim(local_ray, catalog, tmp_path, sim_binary):
    out = tmp_path / "out"
    r = run_batch(catalog, out, quiet=True)
    assert (r["runs"], r["done"], r["failed"], r["skipped"]) == (8, 7, 1, 0)
    assert len(list(out.glob("*.h5"))) == 7
    rows = (out / "summary.csv").read_text().splitlines()
    assert len(rows) == 9
    broken = next(row for row in rows if row.startswith("broken,"))
    assert "failed" in broken and "bad.obj" in broken   # the error sentence names the file
    record = json.loads((out / "sheet3.json").read_text())
    assert record["status"] == "done" and record["stats"]["frames"] == 3

    # a rerun recomputes nothing
    before = mtimes(out)
    r = run_batch(catalog, out, quiet=True)
    assert (r["skipped"], r["done"], r["failed"]) == (8, 7, 1)
    assert mtimes(out) == before

    # a missing output is recomputed, and only that one
    (out / "sheet2.h5").unlink()
    r = run_batch(catalog, out, quiet=True)
    assert r["skipped"] == 7 and r["done"] == 7
    after = mtimes(out)
    changed = {name for name in after if after[name] != before.get(name)}
    assert changed == {"sheet2.h5", "sheet2.json"}

    # the batch runs exactly what pb4u_sim runs: the same positions, bit for bit
    subprocess.run([str(sim_binary), "--scene", str(out / "sheet4.toml"), "--out", str(tmp_path / "cli.h5"),
                    "--quiet", "--threads", "1"], check=True)
    with h5py.File(out / "sheet4.h5") as a, h5py.File(tmp_path / "cli.h5") as b:
        assert a["garment/positions"].shape[0] == 4
        assert np.array_equal(a["garment/positions"][()], b["garment/positions"][()])

    # a changed setting is a new hash: that run is redone
    text = catalog.read_text().replace('"simulation.frames" = [3]', '"simulation.frames" = [2]')
    catalog.write_text(text)
    r = run_batch(catalog, out, quiet=True)
    assert r["skipped"] == 1 and r["done"] == 7   # only the broken one had nothing to redo


def test_catalog_errors_name_the_key_the_file_and_the_line(tmp_path):
    sheet(tmp_path / "a.obj", 5, 0.3)
    cases = [
        ('[grid]\n"garment.mesh" = ["a.obj"]\n"simulation.frames" = [0]\n', "'simulation.frames'", 3),
        ('[grid]\n"garment.mesh" = ["nothing/*.obj"]\n', "matches no file", 2),
        ('[grid]\n"garment.mesh" = "a.obj"\n', "non-empty list", 2),
        ('[[run]]\n"garment.mesh" = "a.obj"\n"output.path" = "x.h5"\n', "not a scene key", 3),
        ('[[run]]\n"garment.mesh" = "missing.obj"\n', "does not exist", 2),
        ('[[run]]\n"garment.mesh" = "a.obj"\n"simulation.speed" = 3\n', "Unknown scene key 'simulation.speed'", 3),
    ]
    for i, (text, phrase, line) in enumerate(cases):
        path = tmp_path / f"c{i}.toml"
        path.write_text(text)
        with pytest.raises(CatalogError) as info:
            catalog = Catalog(path)
            for run in catalog.runs:
                catalog.check(run, tmp_path / "x.toml")
        message = str(info.value)
        assert phrase in message and str(path) in message and f"(line {line})" in message, message


def test_catalog_base_globs_and_names(tmp_path):
    for name in ("tee.obj", "dress.obj"):
        sheet(tmp_path / name, 5, 0.3)
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "base.toml").write_text('[garment]\nmesh = "../tee.obj"\nmaterial = "silk"\n'
                                                   '[simulation]\nframes = 7\n[output]\npath = "x.pc2"\n')
    path = tmp_path / "catalog.toml"
    path.write_text('base = "scenes/base.toml"\n[grid]\n"garment.mesh" = ["*.obj"]\n'
                    'environment.wind = [[0, 0, 0], [1, 0, 0]]\n[[run]]\nname = "still"\n')
    catalog = Catalog(path)
    names = [r.name for r in catalog.runs]
    assert names == ["dress_0-0-0", "dress_1-0-0", "tee_0-0-0", "tee_1-0-0", "still"]
    settings = catalog.check(catalog.runs[0], tmp_path / "x.toml")
    assert settings.frames == 7 and settings.garment_file.path == tmp_path / "dress.obj"
    assert settings.outputs == []   # the base's output is the batch's to choose
    still = catalog.check(catalog.runs[-1], tmp_path / "x.toml")
    assert still.garment_file.path == tmp_path / "tee.obj"   # the base's own path, relative to the base


def test_an_interrupted_batch_resumes(tmp_path, root):
    (tmp_path / "s").mkdir()
    for i in range(6):
        sheet(tmp_path / "s" / f"s{i}.obj", 20, 0.4 + 0.01 * i)
    # runs of a few seconds each (block descent, 20 sweeps a frame), long enough that the interrupt
    # lands while runs remain even when the machine is busy and this loop polls late (at 30 frames
    # a run, a loaded machine let the batch finish all six before the interrupt)
    cat = tmp_path / "catalog.toml"
    cat.write_text('[grid]\n"garment.mesh" = ["s/*.obj"]\n"simulation.frames" = [150]\n"simulation.solver" = ["vbd"]\n')
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(pb4u_cpp.__file__).parent), str(root / "python")]))
    # its own one-worker Ray: the RAY_ADDRESS that this module's Ray session exports would make the
    # batch join that warm two-CPU cluster, where six runs end before the interrupt lands
    env.pop("RAY_ADDRESS", None)
    command = [sys.executable, "-m", "pb4u.batch", "--catalog", str(cat), "--out", str(out), "--workers", "1",
               "--quiet"]
    # a suite started in the background by a shell without job control inherits SIGINT ignored, and
    # Python then installs no KeyboardInterrupt handler: the batch gets the disposition a terminal gives
    proc = subprocess.Popen(command, env=env, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    started = time.time()
    deadline = started + 120
    while time.time() < deadline and not (out.is_dir() and list(out.glob("*.json"))):
        time.sleep(0.2)
    at_interrupt = sorted(p.name for p in out.glob("*")) if out.is_dir() else []
    waited = time.time() - started
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (f"SIGINT after {waited:.1f} s, the output then: {at_interrupt}; "
                                    f"SIGINT here: {signal.getsignal(signal.SIGINT)}; stderr: {err}")
    done = {p.stem for p in out.glob("*.h5")}
    assert 1 <= len(done) < 6, err
    assert not [p for p in out.iterdir() if ".tmp-" in p.name or ".partial-" in p.name]
    # the summary lists every run whose record was on disk when the batch stopped; a run that its
    # worker finished while Ray was shutting down may have come after it, whole, and the rerun counts
    # it as done
    summary = (out / "summary.csv").read_text()
    assert 1 <= summary.count(",done,") <= len(done), (summary, sorted(done))
    rerun = subprocess.run(command, env=env, stderr=subprocess.PIPE, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{len(done)} already done before" in rerun.stderr
    assert len(list(out.glob("*.h5"))) == 6


def test_usd_out_reads_back(local_ray, tmp_path, root):
    pxr = pytest.importorskip("pxr", reason="usd-core is not installed (tools/requirements.txt)")
    from pxr import Usd, UsdGeom

    sheet(tmp_path / "cape.obj", 8, 0.4, height=1.75)
    cat = tmp_path / "catalog.toml"
    cat.write_text(f'[[run]]\nname = "cape"\n"garment.mesh" = "cape.obj"\n"body.mesh" = "{root / "assets" / "body.obj"}"\n'
                   '"simulation.frames" = 4\n"simulation.fps" = 24\n"simulation.refine" = 0\n')
    r = run_batch(cat, tmp_path / "out", fmt="usd", quiet=True)
    assert r["done"] == 1
    stage = Usd.Stage.Open(str(tmp_path / "out" / "cape.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 24 and stage.GetFramesPerSecond() == 24
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, 4)
    with h5py.File(tmp_path / "out" / "cape.h5") as h5:
        for prim, group in (("/Run/Garment", "garment"), ("/Run/Body", "body")):
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(prim))
            positions = h5[f"{group}/positions"][()]
            assert len(mesh.GetPointsAttr().GetTimeSamples()) == positions.shape[0] == 5
            for t in range(5):
                assert np.array_equal(np.asarray(mesh.GetPointsAttr().Get(t)), positions[t])
            faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
            assert np.array_equal(faces, h5[f"{group}/faces"][()])
    # the converter on its own, and its refusal of a file that is not a run
    from pb4u.usd import h5_to_usd, main
    assert main([str(tmp_path / "out" / "cape.h5"), "--out", str(tmp_path / "c.usda")]) == 0
    assert 'def Mesh "Garment"' in (tmp_path / "c.usda").read_text()
    with h5py.File(tmp_path / "empty.h5", "w"):
        pass
    with pytest.raises(ValueError, match="holds no run"):
        h5_to_usd(tmp_path / "empty.h5", tmp_path / "e.usdc")
    assert not list(tmp_path.glob("*.partial-*"))


def test_data_set_on_ray_is_the_same_data_set(local_ray, tmp_path):
    """pb4u.data build computes its garments and motions through the batch's runner: on Ray
    (workers > 1) the file holds exactly what the in-process build holds."""
    from pb4u.data import BuildConfig, build

    def config(workers):
        return BuildConfig(kind="train", train_triangles=400, motions_per_kind=1, garment_types=("tshirt",),
                           max_frames=6, workers=workers)

    build(config(1), tmp_path / "here.h5")
    build(config(2), tmp_path / "ray.h5")
    with h5py.File(tmp_path / "here.h5") as a, h5py.File(tmp_path / "ray.h5") as b:
        names = []
        a.visititems(lambda name, node: names.append(name) if isinstance(node, h5py.Dataset) else None)
        assert len(names) > 10
        for name in names:
            assert np.array_equal(a[name][()], b[name][()]), name
