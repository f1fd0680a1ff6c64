"""Every code block of the README and of the documentation's pages runs as printed: Python blocks in a
fresh interpreter, shell blocks in bash.  The README shows the set-up, one Python and one command-line
example; the rest of the reference text, with its blocks, is in the pages of docs/ (``make docs``)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
# the README first, then the site's pages: a block printed on two of them is run once, where first shown
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "topics").glob("*.md"))]
# a fenced block: the fence (three backticks or more), its info string (a language, or a MyST directive
# such as {toctree}, which is not code), the body, and a closing fence of the same length
FENCE = re.compile(r"^(`{3,})([^`\n]*)\n(.*?)^\1[ \t]*$", flags=re.S | re.M)
# `make test` is the command that runs this very test (CI runs it); `make lab` starts a server and waits
NOT_RUN_HERE = ("make test", "make lab")


def fenced_blocks(text):
    """The (language, body) of every fenced block of a Markdown or MyST text, in order."""
    return [(info.strip().split(" ")[0], body) for _, info, body in FENCE.findall(text)]


def _printed():
    """Every block of every page: (page, language, body)."""
    return [(page.relative_to(ROOT), lang, body) for page in PAGES for lang, body in fenced_blocks(page.read_text())]


def _blocks(kind):
    """The distinct bodies of the blocks of one language, each with the page that shows it first."""
    first = {}
    for page, lang, body in _printed():
        if lang == kind:
            first.setdefault(body, page)
    return [pytest.param(body, id=f"{page}: {body.splitlines()[0][:40]}") for body, page in first.items()]


def test_the_readme_and_the_pages_have_code_blocks():
    in_readme = [lang for lang, _ in fenced_blocks(README)]
    assert in_readme.count("python") >= 1 and in_readme.count("sh") >= 1
    # as many as the README held before its reference text moved into the site's pages
    assert len(_blocks("python")) >= 6 and len(_blocks("sh")) >= 7


def _untracked():
    out = subprocess.run(
        ["git", "status", "--porcelain", "--ignored", "--untracked-files=all"], capture_output=True, text=True, cwd=ROOT
    ).stdout
    keep = (".cache/", ".venv/", ".pytest_cache/", ".hypothesis/")  # build caches are shared with the other tests
    return {ln[3:] for ln in out.splitlines() if ln[:2] in ("??", "!!") and not ln[3:].startswith(keep)}


@pytest.mark.parametrize("body", _blocks("python"))
def test_python_block_runs(body, tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-c", body], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("body", _blocks("sh"))
def test_shell_block_runs(body):
    lines = [ln for ln in body.splitlines() if ln.strip() and not ln.lstrip().startswith(NOT_RUN_HERE)]
    if not lines:
        pytest.skip("only commands that run the tests themselves")
    before = _untracked()
    try:
        proc = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", "\n".join(lines)], capture_output=True, text=True, cwd=ROOT
        )
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    finally:
        for name in sorted(_untracked() - before, reverse=True):  # what the commands wrote: not the user's files
            (ROOT / name).unlink(missing_ok=True)
