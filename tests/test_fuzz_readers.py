"""A bounded mutational fuzz run of every reader (`tests/fuzz_readers.py` for longer runs).

Each reader runs in its own process with a time limit, so a crash (segfault, abort) or a
hang fails the test instead of taking the suite down.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

CASES = {"urdf": 400, "policy": 400, "npz": 300, "demos": 200, "checkpoint": 100}


@pytest.mark.parametrize("kind", sorted(CASES))
def test_mutated_inputs_load_or_raise_a_typed_error(kind):
    script = Path(__file__).parent / "fuzz_readers.py"
    try:
        out = subprocess.run(
            [sys.executable, str(script), kind, str(CASES[kind]), "1"],
            capture_output=True,
            text=True,
            timeout=240,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{kind}: the fuzz run hung (over 240 s)")
    assert out.returncode == 0, f"{kind}: exit {out.returncode}\n{out.stderr[-3000:]}"
    assert out.stdout.strip() == f"ok {CASES[kind]}"
