"""The compiled loop over a generated step (pbsm.compile.loop_source) is mapaccum's function."""

import casadi as ca
import numpy as np
import pytest

from pbsm import compile

needs_cc = pytest.mark.skipif(compile.c_compiler() is None, reason="no C compiler")
N = 7


def _step(name="toy_step"):
    """A small step with the closed loop's shape: state, two per-call inputs, state and an output."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 3)
    x_next = ca.vertcat(x[0] + 0.1 * x[1] * p[0], x[1] - 0.1 * ca.sin(x[0]) + u * p[1])
    y = ca.vertcat(x[0] * x[1], ca.sqrt(1 + u**2), p[2] * x[1])
    return ca.Function(name, [x, u, p], [x_next, y], ["x", "u", "p"], ["x_next", "y"])


def _inputs():
    rng = np.random.default_rng(3)
    return rng.normal(size=2), rng.normal(size=(1, N)), rng.normal(size=(3, N))


@needs_cc
def test_the_loop_is_the_mapaccum_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    step = _step()
    acc = step.mapaccum("toy_acc", N, [0], [0])
    fns = compile.compile_functions([acc], "toy_loop", {"toy_loop": (step, N)})
    loop, acc_c = fns["toy_loop"], fns[acc.name()]
    assert loop.class_name() == "External"
    assert [loop.name_in(i) for i in range(3)] == ["x", "u", "p"] and loop.name_out(1) == "y"
    assert loop.size_in(1) == (1, N) and loop.size_out(0) == (2, N) and loop.size_out(1) == (3, N)
    x0, u, p = _inputs()
    got, want = loop(x0, u, p), acc_c(x0, u, p)
    for a, b in zip(got, want, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    vm = acc(x0, u, p)  # and the VM's mapaccum to rounding
    assert np.allclose(np.asarray(got[0]), np.asarray(vm[0]), rtol=1e-14, atol=1e-14)


@needs_cc
def test_an_output_left_out_is_not_needed(tmp_path, monkeypatch):
    """Called for its second output only (CasADi passes no buffer for the first), the loop keeps its
    state in its own memory and gives the same outputs."""
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    step = _step("toy_step2")
    loop = compile.compile_functions([], "toy_loop2", {"toy_loop2": (step, N)})["toy_loop2"]
    x, u, p = ca.MX.sym("x", 2), ca.MX.sym("u", 1, N), ca.MX.sym("p", 3, N)
    only_y = ca.Function("only_y", [x, u, p], [loop(x, u, p)[1]])
    x0, uu, pp = _inputs()
    assert np.array_equal(np.asarray(only_y(x0, uu, pp)), np.asarray(loop(x0, uu, pp)[1]))


def test_the_vm_fallback_is_the_mapaccum(tmp_path, monkeypatch):
    monkeypatch.setenv("PBSM_NO_COMPILE", "1")
    monkeypatch.setattr(compile, "_warned", set())  # this process's one warning, restored after
    step = _step("toy_step3")
    with pytest.warns(compile.CompileWarning, match="virtual machine"):
        loop = compile.compile_functions([], "toy_loop3", {"toy_loop3": (step, N)})["toy_loop3"]
    assert loop.class_name() != "External"
    x0, u, p = _inputs()
    want = step.mapaccum("m", N, [0], [0])(x0, u, p)
    assert np.array_equal(np.asarray(loop(x0, u, p)[1]), np.asarray(want[1]))


def test_a_step_that_cannot_be_looped_is_refused_naming_the_part():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    with pytest.raises(ValueError, match="first output has 3 rows, its first input 2"):
        compile.loop_source(ca.Function("f", [x, u], [ca.vertcat(x, u)]), N, "f_loop")
    sparse = ca.SX.sym("s", ca.Sparsity.lower(2))
    with pytest.raises(ValueError, match="input i1 of g is not a dense column"):
        compile.loop_source(ca.Function("g", [x, sparse], [x + sparse[0, 0]]), N, "g_loop")


def _buffered(fn, *args):
    """Evaluate ``fn`` through its buffer interface (as the closed loop does): its status and outputs."""
    ins = [
        np.asfortranarray(np.atleast_2d(np.asarray(a, dtype=float)).reshape(fn.size_in(i), order="F"))
        for i, a in enumerate(args)
    ]
    outs = [np.zeros(fn.size_out(i), order="F") for i in range(fn.n_out())]
    buf, evaluate = fn.buffer()
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a.reshape(-1, order="F")))
    for i, a in enumerate(outs):
        buf.set_res(i, memoryview(a.reshape(-1, order="F")))
    evaluate()
    return buf.ret(), outs


@needs_cc
@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_the_loop_reports_an_output_that_is_not_finite_and_writes_them_all(tmp_path, monkeypatch, bad):
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    step = _step("toy_step4")
    loop = compile.compile_functions([], "toy_loop4", {"toy_loop4": (step, N)})["toy_loop4"]
    x0, u, p = _inputs()
    status, outs = _buffered(loop, x0, u, p)
    assert status == 0 and np.all(np.isfinite(outs[1]))
    u[0, N - 2] = bad  # only the second-to-last call's sqrt(1 + u^2) and the states after it
    status, outs = _buffered(loop, x0, u, p)
    assert status == compile.LOOP_NONFINITE
    want = step.mapaccum("m", N, [0], [0])(x0, u, p)
    assert np.array_equal(outs[1], np.asarray(want[1]), equal_nan=True)  # written all the same
    assert not np.isfinite(outs[1][1, N - 2]) and np.all(np.isfinite(outs[1][:, : N - 2]))
    with pytest.raises(RuntimeError):  # a plain CasADi call reports the status as a failure
        loop(x0, u, p)
