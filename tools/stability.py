#!/usr/bin/env python3
"""The stability suite: the command line of pb4u.stability (its documentation: `--help`, or the module's docstring)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))
from pb4u.stability import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
