"""The compiled loop over a generated step (pbsm.compile.loop_source) is mapaccum's function."""

import platform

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


def _steps_of(tmp_path, monkeypatch, step, name):
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    fn, steps = compile.compile_loop(step, N, name, name)
    assert steps is not None
    return fn, steps


def _rows(step, n, x0, *ins, held=()):
    """The inputs of a run of ``n`` calls as LoopSteps takes them (a call a row; held inputs one row)."""
    args = [np.ascontiguousarray(x0, dtype=float)]
    for i, a in enumerate(ins, start=1):
        a = np.atleast_2d(np.asarray(a, dtype=float))
        args.append(np.ascontiguousarray(a[:, :1].T if i in held else a[:, :n].T))
    res = [np.full((n, step.size1_out(i)), -1.0) for i in range(step.n_out())]
    return args, res


@needs_cc
def test_a_run_of_any_length_is_the_mapaccum_of_that_length(tmp_path, monkeypatch):
    step = _step("toy_step5")
    _, steps = _steps_of(tmp_path, monkeypatch, step, "toy_loop5")
    rng = np.random.default_rng(5)
    for n in (1, N, 3 * N + 2):
        x0, u, p = rng.normal(size=2), rng.normal(size=(1, n)), rng.normal(size=(3, n))
        args, res = _rows(step, n, x0, u, p)
        assert steps(n, args, res) == 0
        want = step.mapaccum("m", n, [0], [0])(x0, u, p)
        for got, w in zip(res, want, strict=True):
            assert np.allclose(got.T, np.asarray(w), rtol=1e-15, atol=1e-15)
    # a held input is one row that every call reads: the same as that column repeated
    p_held = np.tile(p[:, :1], (1, n))
    args, res = _rows(step, n, x0, u, p, held=(2,))
    assert args[2].shape == (1, 3) and steps(n, args, res, held=(2,)) == 0
    want = step.mapaccum("m", n, [0], [0])(x0, u, p_held)
    assert np.allclose(res[1].T, np.asarray(want[1]), rtol=1e-15, atol=1e-15)


@needs_cc
def test_a_run_of_any_length_refuses_arrays_that_do_not_fit_naming_them(tmp_path, monkeypatch):
    step = _step("toy_step6")
    _, steps = _steps_of(tmp_path, monkeypatch, step, "toy_loop6")
    x0, u, p = _inputs()
    args, res = _rows(step, N, x0, u, p)
    with pytest.raises(ValueError, match=r"toy_loop6: input 1 has shape \(7, 1\); it needs 8 rows of 1"):
        steps(N + 1, args, [np.zeros((N + 1, 2)), np.zeros((N + 1, 3))])
    with pytest.raises(ValueError, match="output 1 must be a C-contiguous float64 array"):
        steps(N, args, [res[0], np.asfortranarray(res[1])])
    with pytest.raises(ValueError, match="input 1 must be a C-contiguous float64 array"):
        steps(N, [args[0], args[1].astype(np.float32), args[2]], res)
    read_only = res[1].copy()
    read_only.setflags(write=False)
    with pytest.raises(ValueError, match="output 1 is read-only"):
        steps(N, args, [res[0], read_only])
    too_long = r"input 0 has shape \(3,\); it needs 1 rows of 2"  # refused, not cut
    with pytest.raises(ValueError, match=too_long):
        steps(N, [np.zeros(3), *args[1:]], res)
    with pytest.raises(ValueError, match="held input 0; only inputs 1 to 2 can be"):
        steps(N, args, res, held=(0,))
    with pytest.raises(ValueError, match="0 steps; it takes a positive whole number"):
        steps(0, args, res)


def _guarded_step(name):
    """A step whose output is finite though a discarded branch is not (sqrt of a negative number,
    then replaced by zero), and which ignores its last input entry but through a clip (fmin)."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    root = ca.if_else(u > 0, ca.sqrt(u), 0)
    y = ca.vertcat(root, ca.fmin(x[1], p[1]))
    return ca.Function(name, [x, u, p], [ca.vertcat(x[0] + 0.1 * u, x[1] * p[0]), y], ["x", "u", "p"], ["x_next", "y"])


@needs_cc
def test_the_loop_tells_outputs_that_are_not_finite_from_flags_and_inputs(tmp_path, monkeypatch):
    """Finite inputs that overflow are reported (the IEEE flags); a flag raised by a branch that is
    discarded is not (the outputs are scanned and found finite); an input that is not finite but
    leaves the outputs finite is a status of its own, which the chunk function leaves out."""
    step = _guarded_step("toy_step7")
    fn, steps = _steps_of(tmp_path, monkeypatch, step, "toy_loop7")
    x0 = np.array([0.5, 1.0])
    u = -np.ones((1, N))  # every call: sqrt(-1) computed (invalid) and discarded
    p = np.tile([[1.0], [2.0]], (1, N))
    args, res = _rows(step, N, x0, u, p)
    assert steps(N, args, res) == 0 and np.all(np.isfinite(res[1]))
    assert np.array_equal(res[1][:, 0], np.zeros(N))
    status, _ = _buffered(fn, x0, u, p)
    assert status == 0
    big = p.copy()
    big[0] = 1e200  # x[1] grows by 1e200 a call: finite inputs, an overflow at the second call
    ones = np.ones((1, N))  # sqrt(1): no flag but the overflow's
    args, res = _rows(step, N, x0, ones, big)
    assert steps(N, args, res) == compile.LOOP_NONFINITE and not np.all(np.isfinite(res[0]))
    status, _ = _buffered(fn, x0, ones, big)
    assert status == compile.LOOP_NONFINITE
    inf_limit = p.copy()
    inf_limit[1] = np.inf  # fmin(x[1], inf): an infinite limit, finite outputs
    args, res = _rows(step, N, x0, u, inf_limit)
    assert steps(N, args, res) == compile.LOOP_INPUT_NONFINITE and np.all(np.isfinite(res[1]))
    args, res = _rows(step, N, x0, u, inf_limit, held=(2,))
    assert steps(N, args, res, held=(2,)) == 0  # a held limit of infinity: the outputs scanned, all finite
    args[0] = np.array([0.5, np.nan])  # the initial state is checked too
    assert steps(N, args, res, held=(2,)) == compile.LOOP_NONFINITE
    status, outs = _buffered(fn, x0, u, inf_limit)
    assert status == 0 and np.all(np.isfinite(outs[1]))


@needs_cc
def test_a_step_whose_infinite_constant_may_reach_an_output_is_always_scanned(tmp_path, monkeypatch):
    """x * inf raises no flag: the loop cannot know its outputs are finite without reading them; an
    infinite constant that only comparisons read (an infinite limit) leaves the loop as it is."""
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    limited = ca.if_else(u < ca.inf, x + u, x)  # inf read by a comparison only
    safe = ca.Function("toy_step9", [x, u], [limited, ca.vertcat(limited, u)], ["x", "u"], ["x_next", "y"])
    leaky = ca.Function("toy_step10", [x, u], [x + u, ca.vertcat(x, u * ca.inf)], ["x", "u"], ["x_next", "y"])
    assert compile.nonfinite_constants_stay_inside(safe)
    assert not compile.nonfinite_constants_stay_inside(leaky)
    m = ca.MX.sym("m")
    assert not compile.nonfinite_constants_stay_inside(ca.Function("mx", [m], [m * 0]))  # no instructions to read
    for step, want in ((safe, 0), (leaky, compile.LOOP_NONFINITE)):
        _, steps = _steps_of(tmp_path, monkeypatch, step, step.name() + "_loop")
        args, res = _rows(step, N, np.zeros(1), np.ones((1, N)))
        assert steps(N, args, res) == want


@needs_cc
def test_the_loop_restores_the_callers_floating_point_flags(tmp_path, monkeypatch):
    import ctypes
    import ctypes.util

    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the flags' values below are x86-64's")
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    fe_invalid, fe_divbyzero, fe_all = 0x1, 0x4, 0x3D
    step = _guarded_step("toy_step8")
    _, steps = _steps_of(tmp_path, monkeypatch, step, "toy_loop8")
    x0, p = np.array([0.5, 1.0]), np.tile([[1.0], [2.0]], (1, N))
    args, res = _rows(step, N, x0, -np.ones((1, N)), p)
    libm.feclearexcept(fe_all)
    libm.feraiseexcept(fe_divbyzero)
    assert steps(N, args, res) == 0  # the loop cleared the flag raised before it, and found none of its own
    assert libm.fetestexcept(fe_all) == fe_divbyzero  # and gave back the caller's, and only them
    libm.feclearexcept(fe_all)
    assert steps(N, args, res) == 0
    assert libm.fetestexcept(fe_invalid) == 0  # the invalid flag of its discarded branches is not left behind
    # nor that of its checks of an infinite held input (inf - inf) or of an output that is not finite
    held_inf = np.tile([[1.0], [np.inf]], (1, N))
    args, res = _rows(step, N, x0, -np.ones((1, N)), held_inf, held=(2,))
    assert steps(N, args, res, held=(2,)) == 0
    big = np.tile([[1e200], [2.0]], (1, N))
    args, res = _rows(step, N, x0, np.ones((1, N)), big)
    assert steps(N, args, res) == compile.LOOP_NONFINITE
    assert libm.fetestexcept(fe_all) == 0
