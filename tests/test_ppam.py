"""The PPAM membrane model: exact quadrature, virtual work, the smooth fit."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from pbsm.physics import ppam


def test_max_contraction_grows_with_slenderness():
    values = [ppam.max_contraction(r) for r in (4.0, 6.0, 8.0, 10.0, 12.0)]
    assert all(b > a for a, b in zip(values, values[1:], strict=False))
    assert 0.4 < ppam.max_contraction(8.0) < 0.5


def test_force_vanishes_at_max_contraction_and_is_positive_below():
    eps_max = ppam.max_contraction(8.0)
    assert ppam.force_function(eps_max, 8.0) == pytest.approx(0.0, abs=1e-12)
    ft = ppam.force_function(np.linspace(0.01, eps_max - 0.01, 20), 8.0)
    assert np.all(ft > 0) and np.all(np.diff(ft) < 0)


def test_force_grows_like_inverse_sqrt_at_small_contraction():
    """Asymptote of the ideal membrane: f_t ~ pi / ((l0/R) sqrt(6 eps)), error O(sqrt(eps))."""
    eps = np.array([1e-4, 1e-6, 1e-8])
    ratio = ppam.force_function(eps, 8.0) * 8.0 * np.sqrt(6 * eps) / math.pi - 1
    assert np.all(ratio > 0) and np.all(np.diff(ratio) < 0)
    assert np.allclose(ratio[1:] / ratio[:-1], 0.1, rtol=0.05)  # shrinks like sqrt(eps)


@pytest.mark.parametrize("l0_over_R", [6.0, 8.0, 10.0])
def test_virtual_work_dfv_deps_equals_ft(l0_over_R):
    h = 1e-5
    for eps in (0.05, 0.15, 0.25, 0.35):
        dfv = (ppam.volume_function(eps + h, l0_over_R) - ppam.volume_function(eps - h, l0_over_R)) / (2 * h)
        assert dfv == pytest.approx(ppam.force_function(eps, l0_over_R), rel=1e-6)


def test_membrane_state_of_a_nearly_straight_muscle():
    eps, f_t, f_v = ppam.membrane_state(1e8, 8.0)
    assert eps < 1e-6
    assert f_v == pytest.approx(math.pi / 8.0**2, rel=1e-3)  # a cylinder of radius R and length l0


@pytest.mark.parametrize("l0_over_R", [6.0, 8.0, 10.0])
def test_fit_against_quadrature(l0_over_R):
    pf = ppam.fit(l0_over_R)
    eps = np.linspace(0.05, 0.35, 31)
    assert np.max(np.abs(ppam.force_fit(eps, pf) / ppam.force_function(eps, l0_over_R) - 1)) < 2e-3
    assert np.max(np.abs(ppam.volume_fit(eps, pf) / ppam.volume_function(eps, l0_over_R) - 1)) < 2e-4
    assert pf.max_rel_error_force < 5e-3


def test_fit_volume_is_the_integral_of_the_fit_force():
    pf = ppam.fit(8.0)
    eps, h = np.linspace(0.05, 0.35, 7), 1e-6
    dfv = (ppam.volume_fit(eps + h, pf) - ppam.volume_fit(eps - h, pf)) / (2 * h)
    assert np.allclose(dfv, ppam.force_fit(eps, pf), rtol=1e-7)


@pytest.mark.parametrize("eps", [0.0, -0.1, 0.6, math.nan])
def test_exact_functions_refuse_contractions_outside_the_range(eps):
    with pytest.raises(ValueError, match="contraction must lie in"):
        ppam.force_function(eps, 8.0)


@pytest.mark.parametrize("ratio", [1.0, -3.0, math.inf])
def test_refuse_bad_slenderness(ratio):
    with pytest.raises(ValueError, match="l0_over_R"):
        ppam.max_contraction(ratio)


# ---------------------------------------------------------------- the fit kept in the build cache
def _bits(pf: ppam.PPAMFit) -> list[str]:
    return [float(v).hex() for v in (pf.l0_over_R, pf.c_h, *pf.c, pf.v0, *pf.window)] + [
        float(v).hex() for v in (pf.max_rel_error_force, pf.max_rel_error_volume)
    ]


@pytest.fixture
def store(tmp_path, monkeypatch):
    """A build cache of its own, and the states of the membrane computed (the fit's work: 500 a fit)."""
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    calls = []
    state = ppam.membrane_state
    monkeypatch.setattr(ppam, "membrane_state", lambda *a: calls.append(a) or state(*a))
    ppam.fit.cache_clear()
    yield tmp_path / "ppam", calls
    ppam.fit.cache_clear()


def _fit_counting(calls, l0_over_R=8.0):
    """A fit as a new process makes it, and how many membrane states it computed."""
    ppam.fit.cache_clear()
    calls.clear()
    return ppam.fit(l0_over_R), len(calls)


def test_a_fit_is_computed_once_and_read_back_to_the_bit(store, monkeypatch):
    folder, calls = store
    first, work = _fit_counting(calls)
    assert work == 500 and len(list(folder.iterdir())) == 1
    again, work = _fit_counting(calls)
    assert work == 0 and _bits(again) == _bits(first)
    other, work = _fit_counting(calls, 6.0)  # another l0/R: another key
    assert work == 500 and len(list(folder.iterdir())) == 2 and other.c_h != first.c_h
    monkeypatch.setenv("PBSM_CACHE_DIR", "")  # no cache: computed, the same
    unstored, work = _fit_counting(calls)
    assert work == 500 and _bits(unstored) == _bits(first)


def _edit_key(text: str) -> str:
    doc = json.loads(text)
    key = json.loads(doc["key"])
    key["versions"]["numpy"] += ".other"
    return json.dumps({**doc, "key": json.dumps(key, sort_keys=True)})


def _edit_fit(**values):
    def edit(text: str) -> str:
        doc = json.loads(text)
        fit = {k: v for k, v in {**doc["fit"], **values}.items() if v is not None}
        return json.dumps({**doc, "fit": fit})

    return edit


@pytest.mark.parametrize(
    "spoil",
    [
        lambda path: path.write_text("not a fit"),
        lambda path: path.write_text(path.read_text()[:100]),
        lambda path: path.write_text(_edit_key(path.read_text())),
        lambda path: path.write_text(_edit_fit(c_h=float("nan"))(path.read_text())),
        lambda path: path.write_text(_edit_fit(c=[1.0, 2.0])(path.read_text())),
        lambda path: path.write_text(_edit_fit(v0=None)(path.read_text())),
        lambda path: path.write_text(_edit_fit(v0="0.05")(path.read_text())),
        lambda path: path.write_text(path.read_text() + " " * 5000),
        lambda path: path.write_text("[" * 4000),
        lambda path: (path.unlink(), os.mkfifo(path)),
        lambda path: (path.unlink(), path.symlink_to("/dev/zero")),
    ],
    ids=["garbage", "truncated", "other-key", "nan", "short-c", "missing", "string", "big", "deep", "fifo", "dev-zero"],
)
def test_a_stored_fit_that_is_not_whole_or_not_the_one_asked_for_is_computed_again(store, spoil):
    folder, calls = store
    first, _ = _fit_counting(calls)
    (path,) = folder.iterdir()
    spoil(path)
    again, work = _fit_counting(calls)  # neither hangs nor fills the memory
    assert work == 500 and _bits(again) == _bits(first)
    assert path.is_file() and not path.is_symlink()  # replaced by the fit
    assert _fit_counting(calls) == (again, 0)


def test_a_cache_that_cannot_hold_the_fit_computes_it(store):
    folder, calls = store
    folder.parent.mkdir(exist_ok=True)
    folder.write_text("a file where the folder goes")
    first, work = _fit_counting(calls)
    again, work_again = _fit_counting(calls)
    assert work == work_again == 500 and _bits(again) == _bits(first)


_BUILD = """
import sys
from pbsm import params
from pbsm.physics import ppam
from pbsm.scenarios import simulate
calls = []
state = ppam.membrane_state
ppam.membrane_state = lambda *a: calls.append(a) or state(*a)
simulate.closed_loop_parts(params.load_manipulator(), params.load_controllers(), "method2")
print(len(calls), sorted(m for m in sys.modules if m.split(".")[0] == "scipy"))
"""


def test_a_closed_loop_built_with_its_fit_stored_computes_no_membrane_and_loads_no_scipy(tmp_path):
    """What a run builds before its loop: the plant's and the controller's muscles, from the fit.  The
    first process computes the fit (500 states of the membrane, by SciPy's root search); the next reads
    it, so neither the states nor SciPy's import (0.7 s, most of a run's start-up) are paid again."""
    env = {**os.environ, "PBSM_CACHE_DIR": str(tmp_path)}

    def build():
        proc = subprocess.run([sys.executable, "-c", _BUILD], env=env, capture_output=True, text=True, check=True)
        return proc.stdout.split(maxsplit=1)

    work, scipy = build()
    assert int(work) == 500 and "scipy.optimize" in scipy
    assert build() == ["0", "[]\n"]
