"""Four runs in AVX lanes (pbsm.lanes): every operation and the closed loop bit for bit against the
scalar build, each lane's status, slices, padding lanes, and the processor's flags."""

import casadi as ca
import numpy as np
import pytest

from pbsm import compile, lanes
from pbsm.control import controllers
from pbsm.scenarios import experiments, simulate, sweep

needs_lanes = pytest.mark.skipif(not lanes.available(), reason="lanes need a processor with AVX2")


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _every_operation() -> ca.Function:
    """A step whose state is held and whose output applies every operation the lanes write to the
    per-call input ``u`` (six values a call)."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 6)
    a, b, c = u[0], u[1], u[2]
    exprs = [
        a + b, a - b, a * b, a / b, ca.fmax(a, b), ca.fmin(a, b), a < b, a <= b, a == b, a != b,
        ca.logic_and(a, b), ca.logic_or(a, b), ca.if_else(c > 0, a, 0.0), -a, a * a, 2 * a, ca.sqrt(a),
        ca.fabs(a), ca.floor(a), ca.ceil(a), ca.logic_not(a), ca.sign(a), ca.sin(b), ca.cos(b), ca.sin(c),
        ca.tan(a), ca.asin(a), ca.acos(a), ca.atan(a), ca.exp(a), ca.log(a), ca.sinh(a), ca.cosh(a), ca.tanh(a),
        ca.erf(a), ca.power(a, b), ca.atan2(a, b), ca.fmod(a, b), ca.copysign(a, b),
        u[3] * ca.inf, u[4] + np.nan,
    ]  # fmt: skip
    return ca.Function("every_op", [x, u], [x * 1.0, ca.vertcat(*exprs)], {"cse": True})


SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, -2.5, 3.0, 1e-310, -1e-310, 1e300, -1e300, np.inf, -np.inf, np.nan, 7.25]


@needs_lanes
def test_every_operation_is_the_scalar_builds_bit_for_bit(rng, tmp_path, monkeypatch):
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    fn = _every_operation()
    assert lanes.supported(fn) is None
    scalar = compile.compile_functions([fn], "lanes_ops")["every_op"]
    steps = lanes.compile_lanes(fn, "every_op_lanes", "lanes_ops_lanes")
    assert steps is not None
    pairs = np.array([(a, b) for a in SPECIAL for b in SPECIAL])
    n = len(pairs)
    per_lane = []
    for lane in range(lanes.LANES):
        u = np.empty((n, 6))
        u[:, :2] = np.roll(pairs, lane, axis=0)
        u[:, 2:] = rng.normal(size=(n, 4)) * 10.0 ** rng.integers(-3, 4, size=(n, 4))
        per_lane.append(u)
    x0 = np.array([0.25, -3.0])
    res = [[np.empty((n, 2)) for _ in per_lane], [np.empty((n, fn.size1_out(1))) for _ in per_lane]]
    lanes_status = steps(n, [x0, per_lane], res)
    assert lanes_status == [compile.LOOP_NONFINITE] * lanes.LANES  # the inf and NaN columns
    for lane, u in enumerate(per_lane):
        for k in range(n):
            x_next, y = (np.asarray(v).ravel() for v in scalar(x0, u[k]))
            assert np.array_equal(_bits(res[0][lane][k]), _bits(x_next))
            assert np.array_equal(_bits(res[1][lane][k]), _bits(y)), (lane, k, u[k], res[1][lane][k], y)


def test_an_operation_the_lanes_do_not_write_is_refused():
    x = ca.SX.sym("x")
    assert "operation the lanes do not write" in lanes.supported(ca.Function("f", [x], [ca.erfinv(x)]))
    mx = ca.MX.sym("x")
    assert "is not an SX function" in lanes.supported(ca.Function("g", [mx], [mx]))
    assert lanes.compile_lanes(ca.Function("f", [x], [ca.erfinv(x)]), "f_lanes", "f_lanes") is None
    v = ca.SX.sym("v", 2)
    assert "first output has 1 rows" in lanes.supported(ca.Function("h", [v], [v[0]]))


@pytest.fixture(scope="module")
def circle(man, ctl, exp):
    spec = controllers.CONTROLLERS["method2"]
    gains = np.asarray(controllers.controller_gains(spec, ctl, man.sampling.period_s))
    return spec, gains, experiments.reference("circle", man, exp).head(1500)


@needs_lanes
@pytest.mark.parametrize(("name", "runs", "threads"), [("method2", 6, 2), ("method1", 3, 1)])
def test_a_batch_in_lanes_is_its_runs_bit_for_bit(man, ctl, exp, name, runs, threads):
    spec = controllers.CONTROLLERS[name]
    gains = controllers.controller_gains(spec, ctl, man.sampling.period_s)
    ref = experiments.reference("circle", man, exp).head(1300)
    mus = sweep.run_model_errors(ctl, runs, 11)
    assert simulate.lane_runner(man, ctl, spec) is not None
    batch = simulate.simulate_batch(man, ctl, spec, ref, gains, mus, threads=threads)
    for b, res in enumerate(batch):
        single = simulate.simulate(man, ctl, spec, ref, gains, mus[:, b])
        assert np.array_equal(res.outputs, single.outputs) and np.array_equal(res.q, single.q), b
        assert np.array_equal(res.dq, single.dq) and np.array_equal(res.p, single.p), b
        assert res.meta["mu"] == mus[:, b].tolist()


def _lane_inputs(man, ctl, spec, ref):
    run = simulate.chunk_runner(man, ctl, spec)
    refs, hands, fault_in, _, x0 = simulate._sample_inputs(man, ctl, spec, ref, run)
    return refs, hands, fault_in, x0


@needs_lanes
def test_each_lane_has_its_own_status(man, ctl, circle):
    spec, gains, ref = circle
    steps, trusted = simulate.lane_runner(man, ctl, spec)
    assert trusted
    refs, hands, fault_in, x0 = _lane_inputs(man, ctl, spec, ref)
    n = len(ref)
    mu = np.asarray(ctl.model_error.vector(1.0))
    nan_state = x0.copy()
    nan_state[2] = np.nan  # a NaN joint speed: that run is NaN from its first sample
    bad_ref = refs.copy()
    bad_ref[700, 0] = np.nan  # a NaN in a reference the law reads and its clamps swallow (as in the scalar loop)
    big = x0.copy()
    big[4] = 1e300  # a finite pressure so large that the step overflows
    unread = refs.copy()
    unread[300, 4] = np.nan  # a NaN in the tip reference, which method 2 does not read
    res = [[np.empty((n, x0.size)) for _ in range(4)], [np.empty((n, simulate.N_Y)) for _ in range(4)]]
    args = [[x0, nan_state, big, x0], [refs, refs, refs, unread], hands, fault_in, gains, mu]
    status = steps(n, args, res, held=(3, 4, 5))
    assert status == [0, compile.LOOP_NONFINITE, compile.LOOP_NONFINITE, compile.LOOP_INPUT_NONFINITE]
    assert np.isfinite(res[0][0]).all() and np.isfinite(res[0][3]).all() and not np.isfinite(res[0][1][0]).all()
    assert np.array_equal(res[0][0], res[0][3])  # the unread NaN changed nothing
    args = [x0, [refs, bad_ref, refs, refs], hands, fault_in, gains, mu]
    assert steps(n, args, res, held=(3, 4, 5)) == [0, compile.LOOP_INPUT_NONFINITE, 0, 0]


@needs_lanes
def test_slices_and_padding_lanes_change_nothing(man, ctl, circle, monkeypatch):
    spec, gains, ref = circle
    steps, _ = simulate.lane_runner(man, ctl, spec)
    refs, hands, fault_in, x0 = _lane_inputs(man, ctl, spec, ref)
    n = len(ref)
    mus = [np.ascontiguousarray(m) for m in sweep.run_model_errors(ctl, 3, 5).T]

    def run(count):
        res = [[np.empty((n, x0.size)) for _ in range(count)], [np.empty((n, simulate.N_Y)) for _ in range(count)]]
        assert steps(n, [x0, refs, hands, fault_in, gains, mus[:count]], res, held=(3, 4, 5)) == [0] * count
        return res

    whole = run(3)
    monkeypatch.setattr(compile, "LOOP_SLICE_STEPS", 7)  # 215 slices, each from the state the last wrote
    sliced = run(3)
    one = run(1)  # three padding lanes
    for i in range(2):
        for lane in range(3):
            assert np.array_equal(whole[i][lane], sliced[i][lane])
        assert np.array_equal(one[i][0], whole[i][0])
    with pytest.raises(ValueError, match="one array .or None. per run, for 1 to 4 runs"):
        steps(n, [x0, refs, hands, fault_in, gains, mus[0]], [[None] * 5, [None] * 5])
    with pytest.raises(ValueError, match="input 5 has 2 arrays for 3 runs"):
        steps(n, [x0, refs, hands, fault_in, gains, mus[:2]], [[None] * 3, [None] * 3], held=(3, 4, 5))


def test_the_build_flags_change_no_result(man, ctl, circle, monkeypatch, tmp_path):
    # the project's flags, the processor's included, against a plain -O2 build
    spec, gains, ref = circle
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    step = simulate.closed_loop_step(man, ctl, spec)
    refs, hands, fault_in, x0 = _lane_inputs(man, ctl, spec, ref)
    mu = np.asarray(ctl.model_error.vector(1.0))
    plain = ("-O2", "-fPIC", "-shared", "-std=gnu89")
    runs = []
    for flags in (compile.CFLAGS, plain):
        monkeypatch.setattr(compile, "CFLAGS", flags)
        _, steps = compile.compile_loop(step, 10, "flags_loop", "pbsm_flags_test")
        out = (np.empty((len(ref), x0.size)), np.empty((len(ref), simulate.N_Y)))
        assert steps(len(ref), (x0, refs, hands, fault_in, gains, mu), out, held=(3, 4, 5)) == 0
        runs.append(out)
    assert len(list(tmp_path.glob("pbsm_flags_test-*.so"))) == 2  # two libraries, named by their commands
    assert all(np.array_equal(a, b) for a, b in zip(*runs, strict=True))


def test_the_processors_flags(monkeypatch, tmp_path):
    info = tmp_path / "cpuinfo"
    monkeypatch.setattr(compile, "_CPUINFO", info)
    monkeypatch.setattr(compile.platform, "machine", lambda: "x86_64")
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma\n")
    assert compile.host_flags() == compile.AVX2_FLAGS
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx\n")
    assert compile.host_flags() == ()
    info.unlink()
    assert compile.host_flags() == ()
    monkeypatch.setattr(compile.platform, "machine", lambda: "aarch64")
    assert compile.host_flags() == ()


def test_without_lanes_a_batch_runs_one_run_a_call(man, ctl, circle, monkeypatch):
    spec, gains, ref = circle
    monkeypatch.setattr(lanes, "available", lambda: False)
    monkeypatch.setattr(simulate, "_LANE_RUNNERS", {})
    assert simulate.lane_runner(man, ctl, spec) is None
    mus = sweep.run_model_errors(ctl, 2, 3)
    batch = simulate.simulate_batch(man, ctl, spec, ref.head(400), gains, mus, threads=2)
    single = simulate.simulate(man, ctl, spec, ref.head(400), gains, mus[:, 1])
    assert np.array_equal(batch[1].outputs, single.outputs)


def test_a_library_without_a_compiler_is_not_built(monkeypatch):
    monkeypatch.setenv("PBSM_NO_COMPILE", "1")
    monkeypatch.setattr(compile, "_warned", set())
    with pytest.warns(compile.CompileWarning, match="no C compiler found: nolib is not built"):
        assert compile.build_library("int f(void) { return 0; }", "nolib") is None
