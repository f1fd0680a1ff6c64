"""Shared fixtures: the default parameter sets and a seeded random generator; helpers for the command
line and for a plug-in installed as a package would install it.  (Each notebook with figures
selects the inline backend in its first cell, whatever MPLBACKEND says.)
"""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from pbsm import params


@pytest.fixture(scope="session")
def man():
    return params.load_manipulator()


@pytest.fixture(scope="session")
def ctl():
    return params.load_controllers()


@pytest.fixture(scope="session")
def exp():
    return params.load_experiments()


@pytest.fixture
def rng():
    return np.random.default_rng(20070410)


def run_pbsm(*args):
    """The ``pbsm`` command in a subprocess (exit status and stderr as a user sees them)."""
    return subprocess.run([sys.executable, "-m", "pbsm.faces.cli", *args], capture_output=True, text=True)


def assert_one_line_error(proc, needle):
    """Exit status 2, one line on stderr containing ``needle``, no traceback."""
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def integrating_pi(io):
    """A user's controller: a joint PI on Delta-p with gravity compensation whose integral is its state
    (so that a declared state must be carried between samples)."""
    from pbsm.control.controllers import ControllerOutput

    e = io.q_d - io.q
    integral = io.state + io.period_s * e
    dp = io.model.gravity_delta_p(io.q) + io.param("kp") * e + io.param("ki") * integral
    return ControllerOutput(dp=dp, state_next=integral, law=e)


def install_plugin(folder, module: str, name: str) -> dict:
    """A proportional controller ``name`` on Delta-p as the installed package ``module`` in ``folder``:
    its module, and the dist-info that names it in the entry-point group ``pbsm.control.controllers``.
    Returns the environment in which a subprocess finds it."""
    (folder / f"{module}.py").write_text(
        textwrap.dedent(
            f"""
            from pbsm.control.controllers import Controller, ControllerOutput

            def _build(io):
                dp = io.model.gravity_delta_p(io.q) + io.param("kp") * (io.q_d - io.q)
                return ControllerOutput(dp=dp, state_next=io.state)

            controller = Controller({name!r}, _build, state_size=0, param_names=("kp",), defaults=(2.0,))
            """
        )
    )
    dist = folder / f"{module}-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module.replace('_', '-')}\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[pbsm.control.controllers]\n{name} = {module}:controller\n")
    return {**os.environ, "PYTHONPATH": str(folder)}
