"""The docstrings' examples run as doctests: every module of the package (the optional compiled peers of
the bench, which need Numba or JAX, only where those are installed)."""

import doctest
import importlib
import importlib.util
import pkgutil

import pytest

import pbsm

OPTIONAL = {"pbsm.faces.bench.numba_peer": "numba", "pbsm.faces.bench.jax_peer": "jax"}
MODULES = sorted(m.name for m in pkgutil.walk_packages(pbsm.__path__, "pbsm.") if m.name != "pbsm.__main__")


@pytest.mark.parametrize("name", MODULES)
def test_the_docstring_examples_run(name):
    needs = OPTIONAL.get(name)
    if needs is not None and importlib.util.find_spec(needs) is None:
        pytest.skip(f"{name} needs {needs}")
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed (run doctest on it)"


def test_there_are_examples_to_run():
    count = sum(
        len(t.examples)
        for n in MODULES
        if n not in OPTIONAL
        for t in doctest.DocTestFinder().find(importlib.import_module(n))
    )
    assert count >= 20
