"""The ``pbsm`` command line: bad input is one line and exit status 2."""

import subprocess
import sys

import pytest

from pbsm import cli


def _run(*args):
    return subprocess.run([sys.executable, "-m", "pbsm.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        (["codegen", "--colour"], "unrecognized arguments: --colour"),
        ([], "the following arguments are required: command"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, needle):
    proc = _run(*args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_codegen_into_a_foreign_folder_is_refused(tmp_path, capsys):
    (tmp_path / "keep.c").write_text("int main(void) { return 0; }\n")
    assert cli.main(["codegen", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "keep.c" in err[0] and "--force" in err[0]
    assert (tmp_path / "keep.c").read_text().startswith("int main")


def test_reproduce_writes_the_model_figures(tmp_path):
    assert cli.main(["reproduce", "--out", str(tmp_path)]) == 0
    assert {p.name for p in tmp_path.glob("*.png")} >= {"fig03_configuration.png", "fig04_torque_functions.png"}
