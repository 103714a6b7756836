"""pb4u_sim: statistics for good meshes; one line on stderr and a non-zero exit for bad ones."""
from __future__ import annotations

import subprocess


def run(binary, *args):
    return subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True, timeout=120)


def test_prints_statistics(sim_binary, root):
    result = run(sim_binary, "--garment", root / "tests" / "data" / "two_pieces.obj")
    assert result.returncode == 0, result.stderr
    assert "vertices 8, triangles 4, edges 10, boundary loops 2" in result.stdout
    assert result.stderr == ""


def test_makehuman_pair(sim_binary, shared_data):
    result = run(sim_binary, "--garment", shared_data / "makehuman" / "female_tshirt.obj",
                 "--body", shared_data / "makehuman" / "female_body_generic.obj", "--threads", "2")
    assert result.returncode == 0, result.stderr
    assert "vertices 1311, triangles 2524" in result.stdout
    assert "vertices 13868, triangles 27732" in result.stdout
    assert "threads 2" in result.stdout


def test_bad_file_gives_one_line_and_exit_code(sim_binary, tmp_path):
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    for args in (["--garment", bad], ["--garment", tmp_path / "missing.obj"],
                 ["--garment", tmp_path / "x.unknown"]):
        result = run(sim_binary, *args)
        assert result.returncode != 0
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("pb4u_sim: error: "), result.stderr
        assert result.stdout == ""


def test_usage_errors(sim_binary):
    result = run(sim_binary)
    assert result.returncode != 0 and "--garment is required" in result.stderr
    assert run(sim_binary, "--help").returncode == 0
    assert run(sim_binary, "--version").stdout.strip() != ""
