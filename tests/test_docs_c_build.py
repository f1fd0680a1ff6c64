"""The command that builds the C example (docs/topics/codegen.md), run exactly as printed there."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pbsm.control.pbsmc import PBSMC
from pbsm.faces import cdemo

ROOT = Path(__file__).resolve().parent.parent


PAGE = ROOT / "docs" / "topics" / "codegen.md"


def _docs_build_command() -> str:
    text = PAGE.read_text(encoding="utf-8")
    found = re.findall(r"Build it with `(gcc [^`]+)`", text)
    assert len(found) == 1, f"expected one 'Build it with `gcc ...`' in {PAGE.name}, found {len(found)}"
    return found[0]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="the command needs gcc")
def test_the_documented_c_build_command_builds_a_demo_that_runs_the_law(tmp_path):
    command = _docs_build_command()
    # run from a folder that sees the repository's files under the same relative paths, so the
    # build product (a.out) lands there and not in the checkout
    for name in ("models", "examples"):
        (tmp_path / name).symlink_to(ROOT / name, target_is_directory=True)
    proc = subprocess.run(shlex.split(command), cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, f"`{command}` failed:\n{proc.stderr}"
    gains = [200.0, 100.0, 10.0, 0.4, 10.0, 0.001]
    sigmas = np.array([[0.1, 0.0], [0.05, -0.02], [0.0, 0.0]])
    f, a, allocs = cdemo.run(tmp_path / "a.out", 2, gains, sigmas)
    law = PBSMC(*gains, dim=2)
    expected = np.array([law.step(s) for s in sigmas])
    np.testing.assert_allclose(f, expected, rtol=0, atol=1e-12)
    assert allocs == 0
