"""The example script runs end to end (its own simulated daemon) and writes its plot."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import REPO, _binary


def test_step_series_example(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    env = dict(os.environ, SELFSENSED=str(_binary()), PYTHONPATH=str(REPO / "python" / "src"))
    script = REPO / "python" / "examples" / "step_series.py"
    args = ["--spawn", "--steps", "2um,5um", "--dwell", "0.05", "--out", str(tmp_path)]
    out = subprocess.run(
        [sys.executable, str(script), *args], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert "0 dropped" in out.stdout, out.stdout
    assert (tmp_path / "step-series.png").stat().st_size > 10_000
    assert (tmp_path / "step-series.meta.json").exists()
