"""Sphinx configuration of the pbsm documentation site, built by ``make docs``.

Why Sphinx, myst-nb and the PyData theme: the site has to render the notebooks from their stored
outputs (myst-nb reads them, with ``nb_execution_mode = "off"``), the API reference from the numpydoc
docstrings of ``pbsm.__all__`` (autodoc, autosummary and numpydoc, whose validation also fails the
build on a public name without a docstring), the command line from its own argparse parser
(sphinx-argparse) and the citations from one BibTeX file (sphinxcontrib-bibtex); and ``-W -n`` makes
any warning, any broken cross-reference and any unknown citation an error.  Jupyter Book 2 now builds
on MyST-MD, a Node.js tool without autodoc of Python docstrings; Sphinx is what python-control, NumPy
and SciPy build their documentation with, and the PyData theme is NumPy's and SciPy's.

The source folder is the repository's root (``sphinx-build -c docs . OUT``) so that the notebooks are
read where they are, in ``notebooks/``, neither copied nor linked; ``include_patterns`` keeps the rest of
the repository out.
"""

import importlib
import re
import sys
from pathlib import Path

from sphinx.pycode import ModuleAnalyzer
from sphinx.util import logging

import pbsm

ROOT = Path(__file__).resolve().parent.parent
logger = logging.getLogger(__name__)
sys.path.insert(0, str(ROOT / "docs" / "_ext"))

project = "pbsm"
author = "the pbsm developers"
copyright = "the pbsm developers (MIT licence)"
release = version = pbsm.__version__

root_doc = "docs/index"
include_patterns = ["docs/**", "notebooks/*.ipynb"]
# the folders that hold no page are not even walked (.venv, .git, the results cache)
exclude_patterns = [".*", "pbsm", "tests", "tools", "models", "examples", "results", "build"]
exclude_patterns += ["docs/_build", "docs/_templates", "docs/_root", "docs/_ext", "**/.ipynb_checkpoints"]
templates_path = [str(ROOT / "docs" / "_templates")]

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinxcontrib.bibtex",
    "sphinxarg.ext",
    "notebook_figure",
]

# the notebooks as they are committed: their stored outputs, never re-executed here (nbval checks them)
nb_execution_mode = "off"
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
# a cell's Markdown output (tables of the claims, of Table I) is MyST: tables and math render
nb_render_markdown_format = "myst"
myst_heading_anchors = 3

# the API reference: one page per public name (docs/api.rst), from the numpydoc docstrings
autosummary_generate = True
autodoc_typehints = "none"
# a function named in prose ({py:func}`pbsm.run`) reads as written, without "()" added
add_function_parentheses = False
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
# GL08: the object has no docstring (a public name without one fails the build)
numpydoc_validation_checks = {"GL08"}

bibtex_bibfiles = ["references.bib"]
bibtex_default_style = "unsrt"
bibtex_reference_style = "author_year"

# a broken reference is an error (with -W), with nothing ignored: the signatures carry no type links
# (autodoc_typehints = "none"; numpydoc names the types in text), so no reference points at another
# project, which an offline build could not resolve anyway
nitpicky = True

html_theme = "pydata_sphinx_theme"
html_title = f"pbsm {version}"
html_theme_options = {
    "navigation_with_keys": False,
    "header_links_before_dropdown": 6,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
}
html_extra_path = ["_root"]
html_show_sourcelink = False
html_copy_source = False
# the pages without sub-pages need no section navigation
html_sidebars = {page: [] for page in ("docs/index", "docs/cli", "docs/bibliography", "docs/gallery", "docs/api")}


def _api_names() -> set[str]:
    """The names that docs/api.rst lists in its autosummary tables."""
    text = (ROOT / "docs" / "api.rst").read_text()
    tables = re.findall(r"^\.\. autosummary::\n((?:(?:   .*)?\n)+)", text, flags=re.MULTILINE)
    return {line.strip() for table in tables for line in table.splitlines() if re.fullmatch(r"   \w+", line)}


def _check_api_complete(app) -> None:
    """Warn (an error with -W) unless docs/api.rst lists exactly ``pbsm.__all__`` (but ``__version__``)."""
    public = set(pbsm.__all__) - {"__version__"}
    listed = _api_names()
    if public != listed:
        missing, extra = sorted(public - listed), sorted(listed - public)
        logger.warning(f"docs/api.rst out of step with pbsm.__all__: missing {missing}, not public {extra}")


def _public_data_docstring(app, what, name, obj, options, lines) -> None:
    """The docstring of a public constant (``pbsm.EXPERIMENTS``) is the one beside its assignment in the
    module that defines it, not its type's (a tuple's); a public constant without one is a warning."""
    if what != "data" or not name.startswith("pbsm."):
        return
    short = name.removeprefix("pbsm.")
    module = pbsm._WHERE.get(short)
    doc = ModuleAnalyzer.for_module(module).find_attr_docs().get(("", short)) if module else None
    if not doc:
        logger.warning(f"{name} has no docstring beside its assignment in {module}")
        lines[:] = []
        return
    lines[:] = list(doc)


def _documented_module(refdoc: str) -> str | None:
    """The defining module of the public object that an API page (``docs/generated/pbsm.NAME``) documents."""
    prefix = "docs/generated/pbsm."
    if not refdoc.startswith(prefix):
        return None
    name = refdoc[len(prefix) :]
    return getattr(getattr(pbsm, name, None), "__module__", None) if name in pbsm.__all__ else None


def _resolve(target: str, context: str | None):
    """The object that a Python reference names, imported, or None if it names nothing."""
    candidates = [target] + ([f"{context}.{target}"] if context else [])
    for path in candidates:
        module, _, name = path.rpartition(".")
        for mod, attr in ((path, None), (module, name)):
            if not mod.startswith("pbsm"):
                continue
            try:
                obj = importlib.import_module(mod)
            except ImportError:
                continue
            if attr is None:
                return obj
            if hasattr(obj, attr):
                return getattr(obj, attr)
    return None


def _missing_reference(app, env, node, contnode):
    """Resolve a Python reference that names a pbsm object without a page of its own.

    A public object named by its defining module's path (``pbsm.params.load_manipulator``) links to its
    page in the API reference (``pbsm.load_manipulator``).  A module or a name of the package below the
    public API (``pbsm.scenarios.provenance``, or ``plant_model`` in the docstring of ``pbsm.linearize``,
    relative to its module) has no page: it is shown as code, unlinked, once it is checked to exist.  A
    reference to nothing that imports stays unresolved, and the build fails on it.
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "").lstrip("~.")
    obj = _resolve(target, _documented_module(node.get("refdoc", "")))
    if obj is None:
        return None
    name = getattr(obj, "__name__", target.rpartition(".")[2])
    if name in pbsm.__all__ and getattr(pbsm, name) is obj:
        domain = env.get_domain("py")
        return domain.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], f"pbsm.{name}", node, contnode)
    return contnode


WEB_SCHEMES = ("http", "https", "mailto")
"""The schemes of the links a reader can follow from a page; docutils links any ``scheme://...`` it sees."""


def _unlink_other_schemes(app, doctree) -> None:
    """A URI of another scheme in the text is an address to type, not a link: the command line's
    ``--scheduler ADDRESS (tcp://HOST:PORT)``, which docutils turns into a link a browser cannot open, is
    shown as code."""
    from docutils import nodes

    for ref in list(doctree.findall(nodes.reference)):
        uri = ref.get("refuri", "")
        scheme, sep, _ = uri.partition(":")
        if sep and "://" in uri and scheme.lower() not in WEB_SCHEMES:
            ref.replace_self(nodes.literal(ref.astext(), ref.astext()))


def setup(app):
    app.connect("doctree-read", _unlink_other_schemes)
    app.connect("builder-inited", _check_api_complete)
    app.connect("autodoc-process-docstring", _public_data_docstring)
    app.connect("missing-reference", _missing_reference)
