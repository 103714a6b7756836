"""The benchmark documents are renderings of their committed rows: tools/bench_engine.py and
tools/bench_vbd.py, given --render and the JSON of a run, write the committed Markdown again,
byte for byte (a document edited by hand, or rows changed without it, fails here)."""
from __future__ import annotations

import pytest

from conftest import load_tool


@pytest.mark.parametrize("tool, rows, document", [
    ("bench_engine", "docs/benchmarks.json", "docs/BENCHMARKS.md"),
    ("bench_vbd", "docs/block_descent.json", "docs/BLOCK_DESCENT.md"),
])
def test_render_writes_the_committed_document_again(root, tmp_path, tool, rows, document):
    out = tmp_path / "again.md"
    assert load_tool(tool).main(["--render", str(root / rows), "--out", str(out)]) == 0
    assert out.read_text() == (root / document).read_text()


def test_vbd_parts_prints_each_combination_of_shift_and_chebyshev(capsys):
    """--parts times an iteration with the rigid shift and the Chebyshev step each on or off, and
    prints the four medians (sweep / iteration) without writing the document; with --samples, once
    per sample, then the default's median over the samples against the target."""
    import pb4u_cpp
    threads = pb4u_cpp.num_threads()
    try:
        assert load_tool("bench_vbd").main(["--parts", "--levels", "1", "--threads", "1", "--rounds", "1",
                                            "--repeats", "1", "--sweeps", "2", "--newton-iters", "5",
                                            "--samples", "2", "--spacing", "0"]) == 0
    finally:
        pb4u_cpp.set_num_threads(threads)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("sample 1 of 2, ") and lines[6].startswith("sample 2 of 2, ")
    defaults = []
    for first in (1, 7):
        assert lines[first] == "Lv1, 1 thread(s): median ms of a sweep / of an iteration"
        rows = {line[:20].strip(): line[20:].split("/") for line in lines[first + 1:first + 5]}
        assert set(rows) == {"Chebyshev + shift", "Chebyshev", "plain + shift", "plain"}
        for sweep, iteration in rows.values():
            assert 0 < float(sweep) <= float(iteration)
        defaults.append(float(rows["Chebyshev + shift"][1]))
    # the median over the samples, each sample's figure, and how many meet the target (the figures
    # printed above are rounded to 3 decimals, so they are compared within that rounding)
    assert lines[12] == "median iteration (Chebyshev + shift) over the samples:"
    import re
    import numpy as np
    m = re.fullmatch(r"  Lv1, 1 thread\(s\): ([0-9.]+) ms \(samples ([0-9.]+), ([0-9.]+)\); target 1\.5 ms, met by (\d) of 2",
                     lines[13])
    assert m, lines[13]
    assert abs(float(m.group(1)) - float(np.median(defaults))) <= 0.0011
    for listed, sample in zip((float(m.group(2)), float(m.group(3))), defaults):
        assert abs(listed - sample) <= 0.0051
    if all(abs(d - 1.5) > 0.001 for d in defaults):
        assert int(m.group(4)) == sum(d <= 1.5 for d in defaults)
