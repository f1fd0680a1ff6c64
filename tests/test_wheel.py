"""The package runs when installed: a wheel in a fresh virtual environment, used from outside the tree."""

import json
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """Build the wheel, install it (with its dependencies) into a new venv; return the venv's bin folder."""
    tmp = tmp_path_factory.mktemp("wheel")
    src, dist = tmp / "src", tmp / "dist"
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout.split()
    for name in files:  # the tree as committed (plus new files), so the build leaves nothing in the source tree
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(dist), str(src)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = dist.glob("pbsm-*.whl")
    env_dir = tmp / "venv"
    venv.create(env_dir, with_pip=True)
    bin_dir = env_dir / "bin"
    proc = subprocess.run(
        [str(bin_dir / "python"), "-m", "pip", "install", "--quiet", str(wheel)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    return wheel, bin_dir


def test_the_wheel_ships_the_data(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in [
        "pbsm/models/manipulator.toml",
        "pbsm/models/controllers.toml",
        "pbsm/models/experiments.toml",
        "pbsm/models/generated/pbsm_pbsmc.c",
        "pbsm/models/generated/pbsm_pbsmc.h",
        "pbsm/models/generated/MANIFEST.txt",
        "pbsm/examples/c/pbsmc_demo.c",
        "pbsm/faces/bench/c_loop.c",
        "pbsm/faces/bench/run.py",
        "pbsm/models/tuning.toml",
        "pbsm/py.typed",
    ]:
        assert name in names, name
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names), "the MIT licence text ships"


def test_the_installed_package_runs_from_outside_the_tree(installed, tmp_path):
    _, bin_dir = installed
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["MPLBACKEND"] = "Agg"  # a headless backend: the wheel's venv has no Jupyter
    env["PBSM_CACHE_DIR"] = str(tmp_path / "cache")
    run = [str(bin_dir / "pbsm"), "run", "step", "--controller", "method2", "--json", "step.json"]
    proc = subprocess.run(run, capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((tmp_path / "step.json").read_text())
    assert rec["controller"] == "method2" and rec["metrics"]["overshoot_deg"] is not None
    proc = subprocess.run(
        [str(bin_dir / "pbsm"), "codegen", "--out", "gen"], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert proc.returncode == 0, proc.stderr
    for name in (ROOT / "models" / "generated").iterdir():
        assert (tmp_path / "gen" / name.name).read_bytes() == name.read_bytes(), name.name
    # without --out, the C shipped inside the installed package is not rewritten unasked
    env_dir = bin_dir.parent
    shipped = {p.name: p.read_bytes() for p in env_dir.rglob("pbsm/models/generated/*")}
    assert shipped
    proc = subprocess.run([str(bin_dir / "pbsm"), "codegen"], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 2 and "give --out DIR" in proc.stderr and proc.stderr.count("\n") == 1
    assert {p.name: p.read_bytes() for p in env_dir.rglob("pbsm/models/generated/*")} == shipped
    version = subprocess.run([str(bin_dir / "pbsm"), "--version"], capture_output=True, text=True, env=env)
    assert version.returncode == 0 and version.stdout.startswith("pbsm 0.")
    where = subprocess.run(
        [str(bin_dir / "python"), "-c", "import pbsm; print(pbsm.__file__, pbsm.__version__)"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
    )
    assert str(ROOT) not in where.stdout and "site-packages" in where.stdout
