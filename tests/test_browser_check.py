"""The parts of `make browser-check` (tools/browser_check.py) that need no browser: what it expects of a
stored notebook, how it names a change a save would make, and that a server that fails to start is stopped."""

import importlib.util
import os
import subprocess
import time
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook, new_output

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("browser_check", ROOT / "tools" / "browser_check.py")
browser_check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(browser_check)


def notebook():
    nb = new_notebook(
        metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
        cells=[
            new_markdown_cell("# title"),
            new_code_cell(
                "plot()",
                outputs=[
                    new_output("stream", name="stdout", text="rms 3.4 mm\n"),
                    new_output("display_data", data={"image/png": "iVBORw0KGgo=", "text/plain": "<Figure>"}),
                    new_output("execute_result", data={"image/svg+xml": "<svg/>"}, execution_count=1),
                ],
            ),
            new_code_cell(
                "animate()",
                outputs=[
                    new_output("display_data", data={"text/html": "<table><tr><td>1</td></tr></table>"}),
                    new_output("display_data", data={"text/html": ["<div>\n", '<img id="anim">\n', "</div>"]}),
                ],
            ),
        ],
    )
    return nb


def test_expected_figures_counts_image_outputs_and_embedded_animations():
    assert browser_check.expected_figures(notebook()) == (2, 1)
    assert browser_check.expected_figures(new_notebook(cells=[new_markdown_cell("no output")])) == (0, 0)


def test_the_stored_comparison_notebook_has_figures_to_find():
    stored = nbformat.read(ROOT / "notebooks" / "05_comparison.ipynb", as_version=nbformat.NO_CONVERT)
    assert sum(browser_check.expected_figures(stored)) > 0


def test_first_difference_names_the_line_a_save_would_change():
    nb = notebook()
    text = nbformat.writes(nb)
    model = nbformat.reads(text, as_version=nbformat.NO_CONVERT)
    for cell in model.cells:
        cell.metadata["trusted"] = True  # transient: the server drops it on save
    assert browser_check.first_difference(text, model) == ""
    model.metadata.kernelspec.display_name = "Python 3 (ipykernel)"
    where = browser_check.first_difference(text, model)
    assert '\'"display_name": "Python 3",\'' in where
    assert '\'"display_name": "Python 3 (ipykernel)",\'' in where


def test_notebooks_are_found_as_the_shell_glob_finds_them(tmp_path):
    for name in ("b.ipynb", "a.ipynb", ".hidden.ipynb", "notes.txt"):
        (tmp_path / name).write_text("{}")
    assert browser_check.notebooks(tmp_path) == ["a.ipynb", "b.ipynb"]


def test_descendants_finds_grandchildren():
    parent = subprocess.Popen(["sh", "-c", "sleep 30 & wait"])

    def sleeping():
        # the child is seen between its fork and its exec too, as a copy of the shell: wait for the exec
        found = browser_check.descendants(parent.pid)
        return found if found and all(Path(f"/proc/{pid}/comm").read_text().strip() == "sleep" for pid in found) else []

    try:
        deadline = time.monotonic() + 5
        while not (found := sleeping()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert found, browser_check.descendants(parent.pid)
    finally:
        for pid in browser_check.descendants(parent.pid):
            os.kill(pid, 9)
        parent.kill()
        parent.wait()


@pytest.mark.parametrize(
    "script, message",
    [("exit 3", "exited with status 3 at start"), ("sleep 60 &\necho $! > child\nwait", "did not answer within 1 s")],
)
def test_a_server_that_does_not_start_fails_in_one_line_and_is_stopped(tmp_path, script, message):
    fake = tmp_path / "jupyter"
    fake.write_text(f"#!/bin/sh\ncd {tmp_path}\necho $$ > pid\n{script}\n")
    fake.chmod(0o755)
    state = tmp_path / "state"
    state.mkdir()
    lab = browser_check.Lab(str(fake), tmp_path, state, timeout_s=1.0)
    with pytest.raises(browser_check.CheckFailed, match=message):
        with lab:
            pass
    assert lab.proc.poll() is not None  # stopped, by its PID, also when it never answered
    for pid_file in ("pid", "child"):  # the server and what it started
        if (tmp_path / pid_file).exists():
            assert not browser_check.alive(int((tmp_path / pid_file).read_text()))


def test_the_check_is_not_in_the_wheel():
    assert not (ROOT / "tools" / "__init__.py").exists()
    assert "tools" not in (ROOT / "pyproject.toml").read_text().split("packages = [", 1)[1].split("]", 1)[0]


def test_ci_runs_the_browser_check_after_the_tests_and_the_site_and_stops_on_failure():
    run = (ROOT / ".ci" / "run").read_text().splitlines()
    assert "set -euo pipefail" in run
    assert run.index("make browser-check") > run.index("make docs") > run.index("make test")
    # the check reads the site `make docs` built, where it builds it
    makefile = (ROOT / "Makefile").read_text()
    assert "--site $(DOCS_OUT)/html" in makefile.split("\nbrowser-check:", 1)[1].split("\n\n", 1)[0]


@pytest.mark.parametrize("path", sorted((ROOT / "notebooks").glob("*.ipynb")), ids=lambda p: p.name)
def test_the_notebook_names_its_kernel_as_jupyterlab_does(path):
    """JupyterLab copies the running kernel's spec into the notebook on opening: a stored kernelspec that
    differs marks the notebook modified, and the autosave rewrites the file (what browser-check catches for
    05)."""
    from jupyter_client.kernelspec import KernelSpecManager

    stored = nbformat.read(path, as_version=nbformat.NO_CONVERT).metadata.kernelspec
    installed = KernelSpecManager().get_kernel_spec(stored.name)
    assert (stored.display_name, stored.language) == (installed.display_name, installed.language)


def test_the_site_check_names_a_site_that_was_not_built(tmp_path):
    """Before starting anything: the one line says which page is missing and that `make docs` builds it."""
    import argparse

    why = browser_check.missing_site(tmp_path, "05_comparison.ipynb")
    assert why == f"no index.html in {tmp_path}: `make docs` builds the site"
    (tmp_path / "index.html").write_text("<html></html>")
    assert "no docs/index.html" in browser_check.missing_site(tmp_path, "05_comparison.ipynb")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.html").write_text("<html></html>")
    assert "no notebooks/05_comparison.html" in browser_check.missing_site(tmp_path, "05_comparison.ipynb")
    (tmp_path / "notebooks").mkdir()
    (tmp_path / "notebooks" / "05_comparison.html").write_text("<html></html>")
    assert browser_check.missing_site(tmp_path, "05_comparison.ipynb") == ""
    # check() refuses a missing site before it starts a server or a browser (no playwright needed)
    args = argparse.Namespace(
        notebooks=str(ROOT / "notebooks"), open="05_comparison.ipynb", site=str(tmp_path / "none")
    )
    with pytest.raises(browser_check.CheckFailed, match=r"^no index.html in .*none: `make docs` builds the site$"):
        browser_check.check(args)


def test_site_links_are_the_sites_own_pages_once_each_without_fragments():
    site = "http://127.0.0.1:8000"
    page = f"{site}/notebooks/05_comparison.html"
    hrefs = [
        "#top",
        "../docs/cli.html#experiments",
        "03_method1.html",
        "03_method1.html#fig-03-fig09",
        "https://doi.org/10.1000/x",
        "mailto:a@b",
        "../index.html",
        "/docs/api.html",
    ]
    assert browser_check.site_links(page, hrefs, site) == [
        page,
        f"{site}/docs/cli.html",
        f"{site}/notebooks/03_method1.html",
        f"{site}/index.html",
        f"{site}/docs/api.html",
    ]


def test_the_site_is_served_on_a_loopback_port_with_404_for_what_it_lacks(tmp_path):
    import urllib.error
    import urllib.request

    (tmp_path / "index.html").write_text("<p>site</p>")
    with browser_check.Site(tmp_path) as site:
        assert site.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(f"{site.url}/index.html", timeout=5) as r:
            assert r.status == 200 and r.read() == b"<p>site</p>"
        with pytest.raises(urllib.error.HTTPError) as missing:
            urllib.request.urlopen(f"{site.url}/_images/gone.png", timeout=5)
        assert missing.value.code == 404
    assert not site.thread.is_alive()


def test_a_virtual_memory_limit_is_read_and_named_in_one_line():
    """Under `ulimit -v` Chromium dies at launch and Playwright says only TargetClosedError; the check reads
    the limit and says what it is and what to do (measured: 7.6 and 32 GiB fail, 1 TiB passes)."""
    import sys

    code = (
        "import importlib.util, sys; "
        f"spec = importlib.util.spec_from_file_location('bc', {str(ROOT / 'tools' / 'browser_check.py')!r}); "
        "bc = importlib.util.module_from_spec(spec); spec.loader.exec_module(bc); print(bc.address_space_limit())"
    )
    limited = subprocess.run(
        ["bash", "-c", f'ulimit -v 8000000 && exec "{sys.executable}" -c "{code}"'], capture_output=True, text=True
    )
    assert limited.stdout.strip() == str(8000000 * 1024), limited.stderr
    message = browser_check.memory_limit_message(8000000 * 1024)
    assert message.startswith("Chromium closed under a virtual memory limit of 7812 MiB (ulimit -v)")
    assert "\n" not in message and "ulimit -v unlimited" in message
