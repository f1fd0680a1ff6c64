"""Software in the loop: the generated method-2 tick against the generated plant, in C."""

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pbsm import compile
from pbsm.faces import sil

ROOT = Path(__file__).resolve().parent.parent
TOLERANCE_M = 1e-9  # the tick and the plant are the simulation's own functions: rounding only

pytestmark = pytest.mark.skipif(compile.c_compiler() is None, reason="no C compiler")


def _docs_section() -> str:
    """The documentation's section on the complete controller (docs/topics/codegen.md), to its end."""
    text = (ROOT / "docs" / "topics" / "codegen.md").read_text()
    start = text.index("### The complete controller in a real-time loop")
    end = text.find("\n## ", start)
    return text[start : end if end >= 0 else len(text)]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sil")
    files = {}
    for experiment in sil.SIL_EXPERIMENTS:
        x0, ref = sil.inputs(experiment)
        files[experiment] = sil.write_input(folder / f"{experiment}.bin", x0, ref)
    return files


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    """Built with -Wall -Werror -std=c99 and the heap-call counter."""
    return sil.build(tmp_path_factory.mktemp("build") / "sil", count_alloc=True)


@pytest.fixture(scope="module")
def python_tips():
    return {e: sil.python_tip(e) for e in sil.SIL_EXPERIMENTS}


def test_sil_follows_the_python_closed_loop_without_heap_calls(exe, inputs, python_tips):
    for experiment, path in inputs.items():
        tip, heap_calls = sil.run(exe, path)
        want = python_tips[experiment]
        assert tip.shape == want.shape
        deviation = np.abs(tip - want).max()
        assert deviation <= TOLERANCE_M, f"{experiment}: the C tip is {deviation:.3g} m off the Python loop"
        assert heap_calls == 0
        # the loop follows the reference at all (a tick that did nothing would still match nothing)
        assert np.ptp(tip[:, 0]) > 0.05


def test_sil_under_address_and_undefined_behaviour_sanitizers(tmp_path, inputs, python_tips):
    exe = sil.build(tmp_path / "sil_asan", sanitize=True)
    tip, _ = sil.run(exe, inputs["step"])
    assert np.abs(tip - python_tips["step"]).max() <= TOLERANCE_M


def test_sil_refuses_a_bad_input_file(tmp_path, exe):
    bad = tmp_path / "bad.bin"
    bad.write_bytes(np.array([5.0, 1.0, 2.0]).tobytes())
    proc = subprocess.run([str(exe), str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and "shorter than its 5 periods" in proc.stderr
    with pytest.raises(ValueError, match="x0 must have 12 entries"):
        sil.write_input(tmp_path / "x.bin", np.zeros(3), np.zeros((4, 8)))
    with pytest.raises(ValueError, match="experiment 'push' is not allowed"):
        sil.inputs("push")


def test_the_docs_excerpts_are_the_example_source():
    source = sil.SIL_SOURCE.read_text()
    blocks = re.findall(r"```c\n(.*?)```", _docs_section(), flags=re.S)
    assert len(blocks) == 2
    for block in blocks:
        assert block in source


def test_the_docs_commands_run_as_printed(tmp_path, python_tips):
    (block,) = re.findall(r"```sh\n(.*?)```", _docs_section(), flags=re.S)
    for name in ("models", "examples", ".venv"):
        (tmp_path / name).symlink_to(ROOT / name)
    for line in block.strip().splitlines():
        proc = subprocess.run(["bash", "-euo", "pipefail", "-c", line], cwd=tmp_path, capture_output=True, text=True)
        assert proc.returncode == 0, f"{line}\n{proc.stderr}"
    tip = np.loadtxt(tmp_path / "tip.txt")
    assert np.abs(tip - python_tips["circle"]).max() <= TOLERANCE_M
