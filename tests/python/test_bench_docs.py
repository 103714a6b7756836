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
