"""Results of long simulations kept in the build cache, keyed by everything that determines them.

A stored result is a JSON file in ``results/`` of :func:`pbsm.compile.cache_dir`, named after the
SHA-256 of its key; the key is held in the file too, and a result is used only if the stored key
equals the one asked for (so neither a collision nor a truncated or altered file is ever read as a
result: either is computed again and rewritten).  The key is everything the result is a function of:

* what was asked (:func:`canonical` of the inputs: every field of the parameter sets but their
  provenance, which no computation reads, floats to the bit, arrays by their dtype, shape and bytes);
* the code that computes it: the SHA-256 of every source file of the ``pbsm`` package (so a changed
  law, plant, reference, metric or reduction never reuses an old result), and the versions of Python,
  NumPy, SciPy and CasADi;
* how it is run: the C compiler (its path and ``--version``) and :data:`pbsm.compile.CFLAGS`, or the
  CasADi virtual machine when there is none, and the machine's architecture.

A user's controller is code outside the package, so callers store results of the paper's
controllers only.  A cache that cannot be read or written is simply not used (the result is
computed, nothing is said).  ``PBSM_CACHE_DIR`` empty, or ``PBSM_NO_RESULT_CACHE=1``, turns it off.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pbsm import atomic, compile

__all__ = ["canonical", "code_fingerprint", "key_text", "enabled", "cached"]

_PACKAGE = Path(__file__).resolve().parent.parent
_SOURCE_SUFFIXES = (".py", ".c", ".h")
_VERSIONS = ("numpy", "scipy", "casadi")


def canonical(obj):
    """A JSON-able description of ``obj`` that determines it: dataclasses by their type and every field
    not marked ``internal`` (a parameter set's provenance), floats as ``float.hex`` (exact, ``inf`` and
    ``nan`` included), arrays by dtype, shape and the SHA-256 of their bytes.  Anything else is
    refused with ``TypeError``."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = [f for f in dataclasses.fields(obj) if not f.metadata.get("internal")]
        return {"type": type(obj).__qualname__, "fields": {f.name: canonical(getattr(obj, f.name)) for f in fields}}
    if isinstance(obj, bool | str) or obj is None:
        return obj
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj).hex()
    if isinstance(obj, tuple | list):
        return [canonical(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in sorted(obj.items())}
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return {"dtype": a.dtype.str, "shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}
    raise TypeError(f"{type(obj).__name__} cannot be part of a result's key")


def _sources_digest() -> str:
    h = hashlib.sha256()
    for folder, dirs, files in os.walk(_PACKAGE):  # symbolic links are not followed
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(_SOURCE_SUFFIXES):
                path = Path(folder, name)
                h.update(str(path.relative_to(_PACKAGE)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


_SOURCES = _sources_digest()  # read when the package's modules are imported: the code this process runs


@functools.cache
def _versions() -> dict:
    return {name: importlib.metadata.version(name) for name in _VERSIONS}


@functools.cache
def _compiler(cc: str) -> list:
    proc = subprocess.run([cc, "--version"], capture_output=True, text=True)
    return [cc, proc.returncode, proc.stdout.strip(), list(compile.CFLAGS)]


def code_fingerprint() -> str:
    """SHA-256 of every source file of the package (its path and bytes, as they were when this module
    was imported), the dependencies' versions, the C compiler (or none) and its flags, and the
    architecture."""
    cc = compile.c_compiler()
    about = {
        "sources": _SOURCES,
        "python": sys.version,
        "machine": platform.machine(),
        "versions": _versions(),
        "compiler": None if cc is None else _compiler(cc),
    }
    return hashlib.sha256(json.dumps(about, sort_keys=True).encode()).hexdigest()


def key_text(kind: str, inputs) -> str:
    """The whole key of a result of ``kind`` computed from ``inputs`` (see the module's docstring)."""
    return json.dumps({"kind": kind, "code": code_fingerprint(), "inputs": canonical(inputs)}, sort_keys=True)


def enabled() -> bool:
    """Whether results are stored: not with ``PBSM_NO_RESULT_CACHE=1`` or an empty ``PBSM_CACHE_DIR``."""
    raw = os.environ.get("PBSM_CACHE_DIR")
    return os.environ.get("PBSM_NO_RESULT_CACHE") != "1" and (raw is None or bool(raw.strip()))


def _folder() -> Path:
    return compile.cache_dir() / "results"


def _read(path: Path, key: str):
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != key or "value" not in doc:
        return None
    return doc


def cached(kind: str, inputs, compute: Callable[[], object]):
    """``compute()``, or the result stored for the same key; a result computed here is stored.

    The result must be JSON (numbers, strings, lists, dicts: what :func:`json.loads` gives back as it
    was given, floats to the bit).  ``kind`` names what is stored (a word: letters, digits, ``-``).
    """
    if not enabled():
        return compute()
    key = key_text(kind, inputs)
    path = _folder() / f"{kind}-{hashlib.sha256(key.encode()).hexdigest()[:32]}.json"
    doc = _read(path, key)
    if doc is not None:
        return doc["value"]
    value = compute()
    text = json.dumps({"key": key, "value": value})
    if json.loads(text)["value"] != value:  # not JSON as it is (a tuple, a NaN): not stored
        return value
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_file(path, text, force=True)
    except OSError:
        pass
    return value
