"""The results cache: a sweep asked again is read, not run, and only when everything that determines it
is the same (the parameter sets field by field, the controller, the draws, the package's code, the
compiler); a broken or foreign file is computed again; a user's controller is never stored."""

import dataclasses
import json
import warnings

import numpy as np
import pytest

from pbsm.control import controllers
from pbsm.control.controllers import Controller, ControllerOutput
from pbsm.scenarios import results_cache, sweep

CIRCLE = ("circle (10 s)",)


@pytest.fixture
def store(tmp_path, monkeypatch):
    """The results cache in a folder of its own (the build cache stays where it is)."""
    folder = tmp_path / "results"
    monkeypatch.setattr(results_cache, "_folder", lambda: folder)
    monkeypatch.delenv("PBSM_NO_RESULT_CACHE", raising=False)
    return folder


@pytest.fixture
def counted(monkeypatch):
    """The number of batches actually simulated."""
    calls = []
    real = sweep._batch_metrics

    def batch_metrics(*args, **kwargs):
        calls.append(args[3])
        return real(*args, **kwargs)

    monkeypatch.setattr(sweep, "_batch_metrics", batch_metrics)
    return calls


def _sweep(controller="method2", **kw):
    return sweep.model_error_sweep(controller, **{"runs": 2, "seed": 3, "experiments_run": CIRCLE, **kw})


def _replace(obj, path, value):
    head, *rest = path
    return dataclasses.replace(obj, **{head: _replace(getattr(obj, head), rest, value) if rest else value})


def test_a_sweep_asked_again_is_read_and_equals_the_one_run(store, counted, man, ctl, exp, monkeypatch):
    progress = [], []
    first = _sweep(man=man, ctl=ctl, exp=exp, progress=progress[0].append)
    assert len(counted) == 1 and len(list(store.glob("model-error-sweep-*.json"))) == 1
    again = _sweep(man=man, ctl=ctl, exp=exp, progress=progress[1].append)
    assert len(counted) == 1  # read, not run
    assert again == first and progress[0] == progress[1] == [2]
    monkeypatch.setenv("PBSM_NO_RESULT_CACHE", "1")
    assert _sweep(man=man, ctl=ctl, exp=exp) == first and len(counted) == 2  # what a run gives
    monkeypatch.delenv("PBSM_NO_RESULT_CACHE")
    # every input is part of the key: each of these is run
    heavier = _replace(man, ("arm", "link2", "mass_kg"), 1.1 * man.arm.link2.mass_kg)
    filtered = _replace(ctl, ("estimation", "velocity_filter_time_constant_s"), 0.005)  # not in the gains
    wider = _replace(exp, ("circle", "diameter_m"), 1.1 * exp.circle.diameter_m)
    changes = [{"seed": 4}, {"runs": 3}, {"man": heavier}, {"model_man": heavier}, {"ctl": filtered}, {"exp": wider}]
    for kw in [*changes, {"threads": 1}]:
        before = len(counted)
        other = _sweep(**{"man": man, "ctl": ctl, "exp": exp, **kw})
        assert len(counted) == before + 1, kw
        assert other["per_run"] != first["per_run"] or "threads" in kw, kw
    before = len(counted)
    _sweep(man=man, ctl=ctl, exp=exp, experiments_run=("circle (10 s)", "step"))  # the circle read, the step run
    assert len(counted) == before + 1
    monkeypatch.setattr(results_cache, "_SOURCES", "another version of the package")
    _sweep(man=man, ctl=ctl, exp=exp)
    assert len(counted) == before + 2  # changed code: run again


def _pd(io):
    dp = io.model.gravity_delta_p(io.q) + io.param("kp") * (io.q_d - io.q)
    return ControllerOutput(dp=dp, state_next=io.state)


def test_a_users_controller_is_never_stored(store, counted):
    controllers.register(Controller("cache-pd", _pd, state_size=0, param_names=("kp",), defaults=(2.0,)))
    try:
        a, b = _sweep("cache-pd"), _sweep("cache-pd")
    finally:
        controllers.unregister("cache-pd")
    assert a == b and len(counted) == 2 and not store.exists()


def _leaves(obj, path=()):
    for f in dataclasses.fields(obj):
        if f.metadata.get("internal"):
            continue
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _leaves(v, (*path, f.name))
        else:
            yield (*path, f.name), v


def _other(v):
    if isinstance(v, bool):
        return not v
    if isinstance(v, int | float):
        return float(np.nextafter(v, np.inf)) if isinstance(v, float) else v + 1
    if isinstance(v, str):
        return v + "x"
    if isinstance(v, tuple):
        return (*v, v[-1]) if v else (0,)
    raise AssertionError(f"a field of type {type(v).__name__}: teach this test to change it")


def test_the_key_sees_every_field_of_the_parameter_sets_and_not_their_provenance(man, ctl, exp):
    for params in (man, ctl, exp):
        key = results_cache.canonical(params)
        leaves = list(_leaves(params))
        assert len(leaves) > 10
        for path, value in leaves:
            changed = _replace(params, path, _other(value))
            assert results_cache.canonical(changed) != key, path
        assert results_cache.canonical(dataclasses.replace(params, provenance=())) == key


def test_the_key_holds_exact_floats_arrays_the_code_and_the_build(monkeypatch):
    canonical = results_cache.canonical
    assert canonical(0.1) != canonical(float(np.nextafter(0.1, 1.0))) and canonical(np.float64(0.1)) == canonical(0.1)
    assert canonical(np.zeros(3)) != canonical(np.zeros((3, 1))) != canonical(np.zeros(3, np.float32))
    assert canonical(np.arange(4.0)) != canonical(np.arange(4.0)[::-1])
    with pytest.raises(TypeError, match="cannot be part of a result's key"):
        canonical(object())
    key = results_cache.key_text("k", [1.0])
    assert results_cache.key_text("k", [1.0]) == key != results_cache.key_text("j", [1.0])
    monkeypatch.setenv("PBSM_NO_COMPILE", "1")  # the virtual machine instead of the compiled loop
    assert results_cache.key_text("k", [1.0]) != key
    monkeypatch.delenv("PBSM_NO_COMPILE")
    monkeypatch.setattr(results_cache, "_versions", lambda: {"numpy": "0"})
    assert results_cache.key_text("k", [1.0]) != key


def test_a_broken_or_foreign_file_is_computed_again(store):
    made = []

    def compute():
        made.append(1)
        return {"rms": [1.5, 2.25e-300]}

    assert results_cache.cached("t", {"a": 1.0}, compute) == {"rms": [1.5, 2.25e-300]} and len(made) == 1
    (path,) = store.glob("t-*.json")
    assert results_cache.cached("t", {"a": 1.0}, compute) == {"rms": [1.5, 2.25e-300]} and len(made) == 1
    path.write_text(path.read_text()[:-5])  # truncated
    assert results_cache.cached("t", {"a": 1.0}, compute) == {"rms": [1.5, 2.25e-300]} and len(made) == 2
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({"key": doc["key"] + " ", "value": {"rms": [0.0]}}))  # another key
    assert results_cache.cached("t", {"a": 1.0}, compute) == {"rms": [1.5, 2.25e-300]} and len(made) == 3
    assert json.loads(path.read_text()) == doc  # rewritten


def test_an_unusable_or_disabled_cache_is_not_used_and_says_nothing(tmp_path, monkeypatch):
    made = []
    (tmp_path / "file").write_text("")
    monkeypatch.setattr(results_cache, "_folder", lambda: tmp_path / "file" / "results")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(2):
            assert results_cache.cached("t", [], lambda: made.append(1) or [0.5]) == [0.5]
    assert len(made) == 2
    monkeypatch.setattr(results_cache, "_folder", lambda: tmp_path / "results")
    for env, value in (("PBSM_CACHE_DIR", ""), ("PBSM_NO_RESULT_CACHE", "1")):
        monkeypatch.setenv(env, value)
        assert not results_cache.enabled()
        results_cache.cached("t", [], lambda: made.append(1) or [0.5])
        monkeypatch.delenv(env)
    assert len(made) == 4 and not (tmp_path / "results").exists()
