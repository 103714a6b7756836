#!/usr/bin/env python3
"""What accuracy costs in time: the command line of pb4u.study (its documentation: `--help`, or the module's docstring)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))
from pb4u.study import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
