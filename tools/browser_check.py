"""The notebooks in the real JupyterLab UI, in headless Chromium (`make browser-check`).

Starts JupyterLab on a free loopback port (chosen by the OS) with a generated token, in the notebooks
folder, and drives Chromium with Playwright: the file browser must list every notebook on disk; the
notebook under test (05 by default) is opened by a double click and rendered from its stored outputs
(nothing is executed; JupyterLab starts an idle kernel, as it does for a user), and must show at least
as many loaded figure images as it stores image outputs (an embedded animation counted as one), no
error or stderr output, and must not be marked modified (an autosave would rewrite the file); a
full-page screenshot of the whole notebook goes to results/ (JupyterLab's windowing is off for the run,
so that every cell is laid out; the check fails if the last cell would not be in the picture). The
notebook files must be byte-identical afterwards and the notebooks folder must hold no new files.

With ``--site DIR`` (the documentation site `make docs` builds, docs/_build/html) the same browser then
opens the site as a reader would, served over HTTP from a loopback port (a static server of this run):
its index page and one notebook's page (05's by default) must load with every request to the site
answered (no 404 or other error status, no failed request), every image on the page loaded, at least as
many figures on the notebook's page as the notebook stores image outputs, no JavaScript error, and every
link of both pages into the site must answer with status 200; a full-page screenshot of each goes to
results/.  Requests beyond the site (the MathJax script, fonts) are blocked and counted, as the network
may be closed.

Jupyter's configuration, data, runtime, settings, workspace and checkpoint folders are private to the
run (a temporary folder), so neither the user's settings nor the run's state leak in or out. The
opened notebook is trusted in that private signature store only, as a reviewer who trusts it would,
so that any JavaScript output it stores (an embedded animation) would run. The server, the browser and
any process they started are stopped by PID on every exit. Any failure ends the run with status 1 and
one line `browser-check: FAILED: ...`; a Chromium that closes under a virtual memory limit (`ulimit -v`,
where Playwright reports only TargetClosedError) is named as such, with the limit.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import hashlib
import http.server
import json
import os
import re
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

IMAGE_MIME = re.compile(r"^image/")
# Chromium's flags on a machine with a closed network and no GPU (background connections refused)
CHROMIUM_ARGS = [
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


class CheckFailed(Exception):
    """A check did not hold; the message is the one line printed."""


def address_space_limit() -> int | None:
    """This process's limit of virtual memory (``ulimit -v``, RLIMIT_AS) in bytes, None if there is none."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    return None if soft == resource.RLIM_INFINITY else soft


def memory_limit_message(limit: int) -> str:
    """What a browser that closed under an address-space limit means (Playwright says only that its target
    closed): Chromium reserves far more address space than it uses, gigabytes for its JavaScript heaps."""
    return (
        f"Chromium closed under a virtual memory limit of {limit / 2**20:.0f} MiB (ulimit -v): it reserves far "
        "more address space than it uses; run without the limit (ulimit -v unlimited)"
    )


def _terminate(signum, frame):  # a signal ends the run through the same cleanup as a failure
    raise SystemExit(f"browser-check: FAILED: interrupted by signal {signum}")


def notebooks(folder: Path) -> list[str]:
    """The notebooks of a folder, as the shell's *.ipynb finds them (hidden files left out)."""
    return sorted(p.name for p in folder.glob("*.ipynb") if not p.name.startswith("."))


def file_hashes(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.ipynb"))}


def folder_entries(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def expected_figures(notebook: dict) -> tuple[int, int]:
    """(image outputs, embedded HTML animations) stored in a notebook's JSON.

    An image output is a display or result carrying an image/* MIME type; an animation is a text/html
    output holding an <img> (matplotlib's to_jshtml draws its frames into one)."""
    images = animations = 0
    for cell in notebook.get("cells", []):
        for out in cell.get("outputs", []):
            if out.get("output_type") not in ("display_data", "execute_result"):
                continue
            data = out.get("data", {})
            if any(IMAGE_MIME.match(k) for k in data):
                images += 1
            elif "text/html" in data:
                html = data["text/html"]
                html = "".join(html) if isinstance(html, list) else html
                if "<img" in html:
                    animations += 1
    return images, animations


def descendants(pid: int) -> list[int]:
    """PIDs of every live process below `pid` (from /proc), so none outlives the server."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        ppid = int(text.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def alive(pid: int) -> bool:
    """Whether a process runs (a zombie, finished but not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def adopt_orphans() -> None:
    """Make this process the reaper of its descendants' orphans (Linux), so none escapes the final sweep."""
    import ctypes

    pr_set_child_subreaper = 36
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_child_subreaper, 1, 0, 0, 0)


def reap() -> None:
    with contextlib.suppress(ChildProcessError):
        while os.waitpid(-1, os.WNOHANG) != (0, 0):
            pass


def running_below() -> dict[int, str]:
    """Live (not zombie) processes below this one, by PID, with their names."""
    found = {}
    for pid in descendants(os.getpid()):
        with contextlib.suppress(OSError):
            name = Path(f"/proc/{pid}/comm").read_text().strip()
            if alive(pid):
                found[pid] = name
    return found


def sweep(grace_s: float = 5.0) -> list[str]:
    """Processes still below this one after a grace period (Chromium's helpers, a kernel): stopped by PID,
    reaped, and named."""
    deadline = time.monotonic() + grace_s
    while (left := running_below()) and time.monotonic() < deadline:
        reap()
        time.sleep(0.1)
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    time.sleep(0.1)
    reap()
    return [f"{name} ({pid})" for pid, name in left.items()]


class Lab:
    """A JupyterLab server of this run: started in __enter__, stopped by PID in __exit__."""

    def __init__(self, jupyter: str, root: Path, state: Path, timeout_s: float, extra: tuple[str, ...] = ()):
        self.jupyter, self.root, self.state, self.timeout_s = jupyter, root, state, timeout_s
        self.extra = list(extra)
        self.token = secrets.token_hex(24)
        self.proc: subprocess.Popen | None = None
        self.url = ""
        self.log = state / "jupyterlab.log"
        self.env = dict(os.environ)
        for var, sub in (
            ("JUPYTER_CONFIG_DIR", "config"),
            ("JUPYTER_DATA_DIR", "data"),
            ("JUPYTER_RUNTIME_DIR", "runtime"),
            ("IPYTHONDIR", "ipython"),
        ):
            (state / sub).mkdir()
            self.env[var] = str(state / sub)
        self.env["JUPYTER_TOKEN"] = self.token  # in the environment, not in the command line `ps` shows
        # no news feed prompt over the notebook (it would ask to fetch from a website)
        notification = state / "settings" / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
        notification.parent.mkdir(parents=True)
        notification.write_text(json.dumps({"fetchNews": "false"}))
        # every cell in the page, not only those in view (JupyterLab's default windowing renders the cells
        # near the viewport), so that the screenshot shows the whole notebook
        tracker = state / "settings" / "@jupyterlab" / "notebook-extension" / "tracker.jupyterlab-settings"
        tracker.parent.mkdir(parents=True)
        tracker.write_text(json.dumps({"windowingMode": "none"}))
        self.env["JUPYTER_PLATFORM_DIRS"] = "1"

    def trust(self, notebook: Path) -> None:
        """Sign the notebook in this run's private signature store (the file is not written)."""
        done = subprocess.run(
            [self.jupyter, "trust", str(notebook)], env=self.env, capture_output=True, text=True, timeout=60
        )
        if done.returncode != 0:
            raise CheckFailed(f"jupyter trust {notebook.name} failed: {done.stderr.strip().splitlines()[-1:]}")

    def __enter__(self) -> Lab:
        cmd = [
            self.jupyter,
            "lab",
            "--no-browser",
            "--allow-root",
            "--ServerApp.ip=127.0.0.1",
            "--ServerApp.port=0",  # the OS picks a free port; read back from the runtime file
            "--ServerApp.port_retries=0",
            f"--ServerApp.root_dir={self.root}",
            f"--FileCheckpoints.checkpoint_dir={self.state / 'checkpoints'}",
            f"--LabApp.user_settings_dir={self.state / 'settings'}",
            f"--LabApp.workspaces_dir={self.state / 'workspaces'}",
            "--LabApp.news_url=",
            "--LabApp.extension_manager=readonly",
            "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
            "--ServerApp.terminals_enabled=False",
            *self.extra,
        ]
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, cwd=self.root)
        try:
            return self._wait_until_it_answers()
        except BaseException as e:  # __exit__ is not called when __enter__ fails: stop the server here
            self.__exit__(type(e), e, e.__traceback__)
            raise

    def _wait_until_it_answers(self) -> Lab:
        deadline = time.monotonic() + self.timeout_s
        runtime = self.state / "runtime"
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                status = self.proc.returncode
                raise CheckFailed(f"jupyter lab exited with status {status} at start ({self._last_log()})")
            info = sorted(runtime.glob("jpserver-*.json"))
            if info and not self.url:
                try:
                    port = json.loads(info[0].read_text())["port"]
                    self.url = f"http://127.0.0.1:{port}"
                except (ValueError, KeyError):
                    pass  # being written
            if self.url:
                try:
                    with urllib.request.urlopen(f"{self.url}/api/status?token={self.token}", timeout=2) as r:
                        if r.status == 200:
                            return self
                except (urllib.error.URLError, OSError):
                    pass
            time.sleep(0.2)
        raise CheckFailed(f"jupyter lab did not answer within {self.timeout_s:.0f} s ({self._last_log()})")

    def _last_log(self) -> str:
        lines = [x for x in self.log.read_text(errors="replace").splitlines() if x.strip()] if self.log.exists() else []
        return f"last log line: {lines[-1].strip()}" if lines else "no log"

    def __exit__(self, *exc) -> None:
        if self.proc is None:
            return
        pid = self.proc.pid
        below = descendants(pid)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # the server shuts its kernels down on SIGTERM
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for child in below + descendants(pid):
            if alive(child):
                with contextlib.suppress(ProcessLookupError):  # it may end between the two calls
                    os.kill(child, signal.SIGKILL)
        time.sleep(0.1)
        left = [c for c in below if alive(c)]
        if left and exc[0] is None:
            raise CheckFailed(f"processes of the server still running after it stopped: {left}")


def first_difference(file_text: str, model: dict) -> str:
    """The first line a save of JupyterLab's model would change, written as the server writes it (nbformat);
    empty if a save would write the file's text unchanged."""
    import nbformat

    saved = nbformat.writes(nbformat.from_dict(model), version=nbformat.NO_CONVERT)  # drops transient fields
    old, new = file_text.splitlines(), saved.splitlines()
    for n, (a, b) in enumerate(zip(old, new, strict=False)):
        if a != b:
            return f"line {n + 1} {a.strip()!r} would become {b.strip()!r}"
    return f"{len(old)} lines would become {len(new)}" if len(old) != len(new) else ""


# the notebook panel on show, and the JupyterLab application (exposed by --LabApp.expose_app_in_browser)
PANEL = ".jp-NotebookPanel:not(.lm-mod-hidden)"
WIDGET = "window.jupyterapp.shell.currentWidget"
LOADED_FIGURES = f"""() => Array.from(document.querySelectorAll('{PANEL} .jp-OutputArea-output img'))
    .filter(i => i.complete && i.naturalWidth > 0).length"""


# the notebook's last cell is laid out inside the window (with its output, if it stores one)
LAST_CELL_SHOWN = f"""(outputs) => {{
    const cells = document.querySelectorAll('{PANEL} .jp-Notebook .jp-Cell');
    const last = cells[cells.length - 1];
    if (!last) return false;
    const box = last.getBoundingClientRect();
    const rendered = !outputs || last.querySelector('.jp-OutputArea-output') !== null;
    return box.height > 0 && box.bottom <= window.innerHeight && rendered;
}}"""


class Browser:
    """The checks on the open JupyterLab page."""

    def __init__(self, page, path: Path, timeout_s: float):
        self.page, self.name, self.timeout_ms = page, path.name, timeout_s * 1000
        self.text = path.read_text()
        self.stored = json.loads(self.text)
        self.page_errors: list[str] = []
        page.on("pageerror", lambda e: self.page_errors.append((str(e).strip().splitlines() or [repr(e)])[0]))

    def listing(self, on_disk: list[str]) -> None:
        item = ".jp-FileBrowser .jp-DirListing-item"
        self.page.locator(item).first.wait_for()
        self.page.wait_for_function(f"n => document.querySelectorAll('{item}').length >= n", arg=len(on_disk))
        shown = {t.strip() for t in self.page.locator(".jp-FileBrowser .jp-DirListing-itemText").all_inner_texts()}
        missing = sorted(set(on_disk) - shown)
        if missing:
            raise CheckFailed(f"the file browser does not list {', '.join(missing)} ({len(shown)} entries shown)")

    def open(self) -> None:
        """Open the notebook from the file browser, as a user does, and wait for its cells and its kernel."""
        self.page.locator(".jp-FileBrowser .jp-DirListing-item", has_text=self.name).dblclick()
        self.rendered()

    def rendered(self) -> None:
        self.page.locator(PANEL).first.wait_for()
        cells = f"n => document.querySelectorAll('{PANEL} .jp-Notebook .jp-Cell').length >= n"
        self.page.wait_for_function(cells, arg=len(self.stored["cells"]))
        # the kernel JupyterLab starts for an opened notebook (it runs nothing) must be up before the dirty check
        self.page.wait_for_function(f"() => {WIDGET}?.sessionContext?.session?.kernel?.status === 'idle'")

    def figures(self, want: int, what: str) -> int:
        from playwright.sync_api import Error as PlaywrightError

        try:
            self.page.wait_for_function(f"n => ({LOADED_FIGURES})() >= n", arg=want, timeout=self.timeout_ms)
        except PlaywrightError:
            raise CheckFailed(
                f"{self.name} shows {self.page.evaluate(LOADED_FIGURES)} loaded figure image(s), expected at least "
                f"{want} ({what})"
            ) from None
        return self.page.evaluate(LOADED_FIGURES)

    def no_errors(self) -> None:
        """No error output and nothing on stderr: JupyterLab renders both as the same red text output, a
        traceback or a SyntaxError as much as a warning, so every one of them counts."""
        red = self.page.locator(f'{PANEL} .jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]')
        if red.count():
            last = (red.first.inner_text().strip().splitlines() or [""])[-1].strip()
            raise CheckFailed(f"{self.name} shows {red.count()} error or stderr output(s), the first ends: {last}")
        dialogs = self.page.locator(".jp-Dialog")
        if dialogs.count():
            raise CheckFailed(f"JupyterLab shows a dialog: {' '.join(dialogs.first.inner_text().split())[:120]}")
        if self.page_errors:
            raise CheckFailed(f"JavaScript error in the page: {self.page_errors[0]}")

    def unmodified(self) -> None:
        """Opening must not mark the notebook modified: an autosave (every 120 s) would rewrite the file."""
        # JupyterLab writes the kernel's language info and spec into the notebook once both have arrived
        # bounded: evaluate has no timeout of its own, so a kernel that never answers fails the check
        arrived = self.page.evaluate(
            f"""async (ms) => {{
                const k = {WIDGET}.sessionContext.session.kernel;
                const both = Promise.all([k.info, k.spec]).then(() => true);
                return await Promise.race([both, new Promise(r => setTimeout(() => r(false), ms))]);
            }}""",
            self.timeout_ms,
        )
        if not arrived:
            wait_s = self.timeout_ms / 1000
            raise CheckFailed(f"the kernel of {self.name} did not report its info within {wait_s:.0f} s")
        self.page.wait_for_timeout(500)
        if self.page.evaluate(f"() => {WIDGET}.context.model.dirty"):
            # as the save request would carry it (JSON: undefined fields dropped)
            model = self.page.evaluate(f"() => JSON.parse(JSON.stringify({WIDGET}.context.model.toJSON()))")
            where = first_difference(self.text, model) or "the same text once saved"
            raise CheckFailed(f"opening {self.name} in JupyterLab marks it modified (an autosave rewrites it): {where}")


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    """Serves a folder; logs nothing (a failed request is what the browser's side reports)."""

    def log_message(self, format, *args):  # the base class's signature
        pass


class Site:
    """The built documentation site served over HTTP on a free loopback port (chosen by the OS), for this
    run only: started in __enter__, stopped in __exit__."""

    def __init__(self, root: Path):
        self.root = root
        handler = functools.partial(_QuietHandler, directory=str(root))
        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, name="site", daemon=True)

    def __enter__(self) -> Site:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=5)


SITE_INDEX = "docs/index.html"
"""The site's front page (docs/conf.py: root_doc); the folder's index.html only redirects to it."""


def site_page(notebook: str) -> str:
    """The site's page of a notebook (docs/conf.py reads the notebooks where they are, in notebooks/)."""
    return f"notebooks/{Path(notebook).stem}.html"


def missing_site(folder: Path, notebook: str) -> str:
    """Why the built site in ``folder`` cannot be checked (empty if it can)."""
    for page in ("index.html", SITE_INDEX, site_page(notebook)):
        if not (folder / page).is_file():
            return f"no {page} in {folder}: `make docs` builds the site"
    return ""


def site_links(page_url: str, hrefs: list[str], site_url: str) -> list[str]:
    """The distinct pages of the site a page links to: each href resolved against the page's URL, its
    fragment dropped, kept if the site's server serves it (an outside link, a mailto: is not checked)."""
    found: list[str] = []
    for href in hrefs:
        url, _ = urllib.parse.urldefrag(urllib.parse.urljoin(page_url, href))
        if url.startswith(f"{site_url}/") and url not in found:
            found.append(url)
    return found


# every image of the page, with whether it has loaded; the notebook's output images (myst-nb: .cell_output)
PAGE_IMAGES = "() => Array.from(document.images).map(i => [i.currentSrc || i.src, i.complete && i.naturalWidth > 0])"
OUTPUT_FIGURES = """() => Array.from(document.querySelectorAll('.cell_output img'))
    .filter(i => i.complete && i.naturalWidth > 0).length"""
PAGE_LINKS = "() => Array.from(document.querySelectorAll('a[href]')).map(a => a.getAttribute('href'))"


def check_site(args: argparse.Namespace, browser, stored_images: int) -> str:
    """The built site in the browser: its index and the page of the notebook under test (see the module's
    docstring); returns the summary's part for the site."""
    from playwright.sync_api import Error as PlaywrightError

    root = Path(args.site).resolve()
    shots = Path(args.screenshot).resolve().parent
    pages = {SITE_INDEX: shots / "site-index.png", site_page(args.open): shots / f"site-{Path(args.open).stem}.png"}
    with Site(root) as site:
        context = browser.new_context(viewport={"width": 1400, "height": 900})
        try:
            page = context.new_page()
            page.set_default_timeout(args.timeout * 1000)
            bad: list[str] = []
            blocked: list[str] = []
            errors: list[str] = []
            ours = site.url + "/"

            def route(r):  # the site's own files only: nothing it needs may come from outside
                if r.request.url.startswith(ours):
                    r.continue_()
                else:
                    blocked.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.on(
                "response",
                lambda r: bad.append(f"{r.status} {r.url}") if r.url.startswith(ours) and r.status >= 400 else None,
            )
            page.on("requestfailed", lambda r: bad.append(f"{r.failure} {r.url}") if r.url.startswith(ours) else None)
            page.on("pageerror", lambda e: errors.append((str(e).strip().splitlines() or [repr(e)])[0]))
            links: list[str] = [f"{ours}index.html"]  # the folder's own index, which redirects to SITE_INDEX
            images = figures = 0
            for rel, shot in pages.items():
                response = page.goto(f"{site.url}/{rel}", wait_until="load")
                if response is None or response.status != 200:
                    raise CheckFailed(f"the site's {rel} answered {response.status if response else 'nothing'}")
                try:
                    page.wait_for_function(
                        f"() => ({PAGE_IMAGES})().every(([src, ok]) => ok || !src.startsWith('{ours}'))"
                    )
                except PlaywrightError:
                    pass  # named below
                unloaded = [src for src, ok in page.evaluate(PAGE_IMAGES) if src.startswith(ours) and not ok]
                if unloaded:
                    raise CheckFailed(
                        f"the site's {rel} shows {len(unloaded)} image(s) not loaded, the first {unloaded[0]}"
                    )
                images += sum(ok for _, ok in page.evaluate(PAGE_IMAGES))
                if rel != SITE_INDEX:
                    figures = page.evaluate(OUTPUT_FIGURES)
                    if figures < stored_images:
                        stored = f"the {stored_images} its notebook stores"
                        raise CheckFailed(f"the site's {rel} shows {figures} loaded figure(s) of {stored}")
                if bad:
                    raise CheckFailed(
                        f"the site's {rel} requested what the site does not answer: {bad[0]} ({len(bad)} in all)"
                    )
                if errors:
                    raise CheckFailed(f"JavaScript error on the site's {rel}: {errors[0]}")
                links += [u for u in site_links(page.url, page.evaluate(PAGE_LINKS), site.url) if u not in links]
                tmp_shot = shot.with_name(f".{shot.name}.tmp.png")
                page.screenshot(path=str(tmp_shot), full_page=True)
                os.replace(tmp_shot, shot)
            (shots / "site-failed.png").unlink(missing_ok=True)
            broken = []
            for url in links:  # every page of the site the two pages link to
                status = context.request.get(url).status
                if status != 200:
                    broken.append(f"{status} {url.removeprefix(ours)}")
            if broken:
                raise CheckFailed(
                    f"{len(broken)} link(s) of the site's pages do not answer 200, the first: {broken[0]}"
                )
        except Exception:
            with contextlib.suppress(Exception):
                page.screenshot(path=str(shots / "site-failed.png"), full_page=True)
            raise
        finally:
            context.close()
    return (
        f"the site's index and {site_page(args.open)} load with every request answered, {images} image(s) loaded "
        f"({figures} figure(s) of the {stored_images} stored), {len(links)} linked page(s) of the site answer 200, "
        f"{len(blocked)} outside request(s) blocked; screenshots "
        + ", ".join(os.path.relpath(p) for p in pages.values())
    )


def check(args: argparse.Namespace) -> str:
    root = Path(args.notebooks).resolve()
    target = root / args.open
    if not target.is_file():
        raise CheckFailed(f"notebook {target} not found")
    if args.site and (why := missing_site(Path(args.site), args.open)):
        raise CheckFailed(why)  # before anything starts
    from playwright.sync_api import sync_playwright

    on_disk = notebooks(root)
    stored = json.loads(target.read_text())
    images, animations = expected_figures(stored)
    if images + animations == 0:
        raise CheckFailed(f"{args.open} stores no figure output, so there is nothing to find")
    hashes_before, entries_before = file_hashes(root), folder_entries(root)
    shot = Path(args.screenshot).resolve()
    shot.parent.mkdir(parents=True, exist_ok=True)
    blocked: list[str] = []
    extra = ("--LabApp.expose_app_in_browser=True",)

    with (
        tempfile.TemporaryDirectory(prefix="browser-check-") as tmp,
        Lab(args.jupyter, root, Path(tmp), args.timeout, extra) as lab,
        sync_playwright() as pw,
    ):
        browser = pw.chromium.launch(
            executable_path=args.chromium,
            headless=True,
            args=CHROMIUM_ARGS + (["--no-sandbox"] if os.geteuid() == 0 else []),
        )
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        try:
            page.set_default_timeout(args.timeout * 1000)

            def route(r):  # nothing beyond this server (the network is closed here anyway)
                if r.request.url.startswith(lab.url):
                    r.continue_()
                else:
                    blocked.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            ui = Browser(page, target, args.timeout)
            page.goto(f"{lab.url}/lab?token={lab.token}")
            ui.listing(on_disk)

            # as stored on a fresh clone: not trusted, so HTML is sanitised and its scripts do not run
            ui.open()
            shown_untrusted = ui.figures(images, f"{images} image output(s) stored")
            ui.no_errors()
            ui.unmodified()

            # trusted in the run's private signature store, as a reviewer would (`jupyter trust`), and reloaded:
            # the animation's script draws its first frame
            lab.trust(target)
            page.reload()
            ui.rendered()
            what = f"{images} image output(s) and {animations} animation(s) stored"
            shown = ui.figures(images + animations, what)
            ui.no_errors()
            ui.unmodified()

            # the whole notebook in one screenshot: the window as tall as the notebook's content
            height = page.evaluate(
                f"() => document.querySelector('{PANEL} .jp-WindowedPanel-outer')?.scrollHeight ?? 0"
            )
            page.set_viewport_size({"width": 1400, "height": min(max(900, height + 200), 30000)})
            page.wait_for_timeout(500)
            outputs = bool(stored["cells"][-1].get("outputs"))
            if not page.evaluate(LAST_CELL_SHOWN, outputs):
                raise CheckFailed(
                    f"the screenshot would not reach the last of the {len(stored['cells'])} cells of {args.open}"
                )
            tmp_shot = shot.with_name(f".{shot.name}.tmp.png")
            page.screenshot(path=str(tmp_shot), full_page=True)
            os.replace(tmp_shot, shot)
            shot.with_name(f"{shot.stem}-failed.png").unlink(missing_ok=True)
        except Exception:
            failed = shot.with_name(f"{shot.stem}-failed.png")
            with contextlib.suppress(Exception):
                page.screenshot(path=str(failed), full_page=True)
            browser.close()
            raise
        try:  # the built documentation site, in the same browser
            site = f"; {check_site(args, browser, images)}" if args.site else ""
        finally:
            browser.close()

    if file_hashes(root) != hashes_before:
        changed = sorted(k for k, v in file_hashes(root).items() if hashes_before.get(k) != v)
        raise CheckFailed(f"notebook file(s) changed on disk while open in JupyterLab: {', '.join(changed)}")
    added = sorted(folder_entries(root) - entries_before)
    if added:
        raise CheckFailed(f"the run left new files in {root.name}/: {', '.join(added[:5])}")
    return (
        f"browser-check: OK: the file browser lists all {len(on_disk)} notebooks; {args.open} "
        f"({len(stored['cells'])} cells) shows {shown_untrusted} figure(s) as stored and {shown} once trusted "
        f"({images} image output(s) + {animations} animation(s) stored), no error or stderr output, not modified; "
        f"{len(blocked)} outside request(s) blocked; screenshot {os.path.relpath(shot)}{site}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--notebooks", default="notebooks", help="the folder JupyterLab serves")
    p.add_argument("--open", default="05_comparison.ipynb", help="the notebook to open and check")
    p.add_argument("--screenshot", default="results/browser-05.png")
    p.add_argument(
        "--site",
        default="",
        help="the built documentation site (docs/_build/html) to check too: its index and --open's page",
    )
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--jupyter", default=str(Path(sys.executable).with_name("jupyter")))
    p.add_argument("--timeout", type=float, default=60.0, help="seconds for the server and for each wait")
    args = p.parse_args(argv)
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        signal.signal(sig, _terminate)
    adopt_orphans()
    t0 = time.monotonic()
    try:
        summary = check(args)
    except CheckFailed as e:
        failure = str(e)
    except Exception as e:  # a Playwright timeout or similar: still one line
        failure = f"{type(e).__name__}: {(str(e).strip().splitlines() or [''])[0]}"
        if type(e).__name__ == "TargetClosedError" and (limit := address_space_limit()):
            failure = memory_limit_message(limit)
    else:
        failure = ""
    finally:
        left = sweep()
    if not failure and left:
        failure = f"processes left running after the run (now stopped): {', '.join(left)}"
    if failure:
        print(f"browser-check: FAILED: {failure}", file=sys.stderr)
        return 1
    print(summary, f"({time.monotonic() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
