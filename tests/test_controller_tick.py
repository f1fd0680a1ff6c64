"""The controller tick: one path from encoder to valves for the simulation and the generated C."""

import re
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import assert_one_line_error, install_plugin, integrating_pi, run_pbsm

from pbsm import compile
from pbsm.control import controller_tick, controllers
from pbsm.control.controllers import N_MODEL_ERROR, Controller
from pbsm.faces import codegen
from pbsm.scenarios import simulate

COMMITTED = codegen.DEFAULT_OUT


@pytest.fixture
def user_pi():
    ctrl = controllers.register(
        Controller(
            "tick-pi", integrating_pi, state_size=2, param_names=("kp", "ki"), defaults=(2.5, 1.0), description="PI"
        )
    )
    yield ctrl
    controllers.unregister("tick-pi")


def _inputs(rng, tick, n):
    """Encoder angles inside the joint ranges, references near them, states and parameters."""
    q = np.vstack([rng.uniform(0.1, 1.6, n), rng.uniform(-2.5, -0.3, n)])
    ref = np.vstack([q + rng.uniform(-0.2, 0.2, (2, n)), rng.uniform(-1, 1, (2, n))])
    ref = np.vstack([ref, rng.uniform(0.1, 0.6, (2, n)), rng.uniform(-0.3, 0.3, (2, n))])
    n_state = tick.size1_in(2)
    state = rng.uniform(-0.05, 0.05, (n_state, n))
    state[-4:-2] = q + rng.uniform(-0.01, 0.01, (2, n))  # q_prev near q
    return [q, ref, state]


def _header_macros(text: str) -> dict[str, str]:
    return dict(re.findall(r"^#define (\w+) (.+?)(?:\s+/\*.*)?$", text, flags=re.M))


def test_the_closed_loop_uses_the_tick(man, ctl, rng):
    """The simulation's step gives exactly the tick's set points, state and diagnostics."""
    ctrl = controllers.get_controller("method1")
    tick = controller_tick.controller_tick_with_model_error(man, ctl, ctrl)
    step = simulate.closed_loop_step(man, ctl, ctrl)
    x0 = simulate.initial_state(man, ctl, [0.8, -1.4], ctrl)
    x0[simulate.state_layout(ctrl)["controller"]] = rng.uniform(-0.01, 0.01, 4)
    ref = np.r_[0.85, -1.35, 0.1, 0.0, 0.3, 0.2, 0.0, 0.1]
    gains = ctrl.parameters(ctl, man.sampling.period_s)
    mu = ctl.model_error.vector(1.0)
    fault = simulate.nominal_faults(man, 1)[0]
    xc_next, y = (np.asarray(v).ravel() for v in step(x0, ref, np.zeros(4), fault, gains, mu))
    q_m = simulate.quantize(man, x0[:2])
    p_set, state_next, diag = (np.asarray(v).ravel() for v in tick(q_m, ref, x0[12:], gains, mu, 1.0))
    ys = simulate.Y.split(y)
    assert np.array_equal(ys["p_ref"], p_set)
    assert np.array_equal(xc_next[12:], state_next)
    assert np.array_equal(np.r_[ys["dp"], ys["law"], ys["saturated"], ys["rejected"], ys["sensor_fault"]], diag)


def test_deployed_tick_is_the_tick_with_a_perfect_model(man, ctl, rng):
    n = 200
    for name in controllers.PAPER_CONTROLLERS:
        full = controller_tick.controller_tick_with_model_error(man, ctl, name)
        tick = controller_tick.controller_tick(man, ctl, name)
        assert tick.name() == f"controller_{name.replace('-', '_')}_step"
        assert tick.name_in() == ["q_meas", "ref", "state", "params"]
        assert tick.name_out() == ["p_set", "state_next", "diag"]
        args = _inputs(rng, tick, n)
        gains = np.tile(controllers.get_controller(name).parameters(ctl, man.sampling.period_s)[:, None], n)
        got = tick.map(n)(*args, gains)
        want = full.map(n)(*args, gains, np.zeros((N_MODEL_ERROR, n)), np.ones((1, n)))
        for a, b in zip(got, want, strict=True):
            assert np.all(np.isfinite(np.array(a)))
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-14, atol=1e-14)
        p_set = np.array(got[0])
        assert p_set.min() >= man.pneumatics.min_pressure_bar and p_set.max() <= man.pneumatics.max_pressure_bar


def test_committed_ticks_compile_and_equal_the_vm(man, ctl, rng, tmp_path):
    """The committed pbsm_controllers.c, built as it is, against the CasADi functions."""
    cc = compile.c_compiler()
    if cc is None:
        pytest.skip("no C compiler")
    lib = tmp_path / "ticks.so"
    cmd = [cc, *compile.CFLAGS, str(COMMITTED / "pbsm_controllers.c"), "-o", str(lib), "-lm"]
    subprocess.run(cmd, check=True)
    n = 300
    for name in controllers.PAPER_CONTROLLERS:
        tick = controller_tick.controller_tick(man, ctl, name)
        built = ca.external(tick.name(), str(lib))
        args = _inputs(rng, tick, n)
        gains = np.tile(controllers.get_controller(name).parameters(ctl, man.sampling.period_s)[:, None], n)
        for a, b in zip(tick.map(n)(*args, gains), built.map(n)(*args, gains), strict=True):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12)


def test_layout_header_documents_every_tick(man, ctl):
    text = (COMMITTED / controller_tick.LAYOUT_HEADER).read_text()
    macros = _header_macros(text)
    assert float(macros["PBSM_TICK_PERIOD_S"]) == man.sampling.period_s
    assert float(macros["PBSM_ENCODER_RAD_PER_COUNT"]) == 2 * np.pi / man.sensor.encoder_counts_per_rev
    for tag, layout in (("REF", controller_tick.REF), ("DIAG", controller_tick.DIAG)):
        assert int(macros[f"PBSM_TICK_SZ_{tag}"]) == layout.size
        for block in layout.names:
            assert int(macros[f"PBSM_TICK_{tag}_{block.upper()}"]) == layout.offset(block)
    for name in controllers.PAPER_CONTROLLERS:
        ctrl = controllers.get_controller(name)
        pre = f"CONTROLLER_{ctrl.ident.upper()}"
        sl = controller_tick.state_layout(ctrl)
        assert int(macros[f"{pre}_SZ_STATE"]) == sl.size
        assert int(macros[f"{pre}_STATE_Q_PREV"]) == sl.offset("q_prev")
        assert int(macros[f"{pre}_STATE_DQ_PREV"]) == sl.offset("dq_prev")
        for i, p in enumerate(ctrl.param_names):
            assert int(macros[f"{pre}_PARAM_{p.upper()}"]) == i
        defaults = macros[f"{pre}_PARAMS_DEFAULT"].strip("{}").split(", ")
        values = [np.inf if v == "INFINITY" else float(v) for v in defaults]
        assert values == ctrl.parameters(ctl, man.sampling.period_s).tolist()
    assert "CONTROLLER_METHOD2_PARAM_KP 0  /* bar/rad */" in text
    assert "CONTROLLER_METHOD1_PARAM_LIMIT 4  /* N */" in text


def test_a_users_controller_gets_its_tick(man, ctl, rng, tmp_path, user_pi):
    written = {p.name for p in codegen.generate(tmp_path / "gen")}
    assert {"pbsm_controllers.c", "pbsm_controllers.h", controller_tick.LAYOUT_HEADER} <= written
    header = (tmp_path / "gen" / "pbsm_controllers.h").read_text()
    assert "int controller_tick_pi_step(const casadi_real** arg" in header
    macros = _header_macros((tmp_path / "gen" / controller_tick.LAYOUT_HEADER).read_text())
    assert macros["CONTROLLER_TICK_PI_SZ_STATE"] == "8" and macros["CONTROLLER_TICK_PI_STATE_Q_PREV"] == "2"
    assert macros["CONTROLLER_TICK_PI_STATE_REJECTED"] == "6"
    assert macros["CONTROLLER_TICK_PI_PARAM_KI"] == "1" and macros["CONTROLLER_TICK_PI_PARAMS_DEFAULT"] == "{2.5, 1.0}"
    # its generated C computes what the CasADi tick computes
    lib = tmp_path / "user.so"
    cmd = [compile.c_compiler(), *compile.CFLAGS, str(tmp_path / "gen" / "pbsm_controllers.c"), "-o", str(lib), "-lm"]
    subprocess.run(cmd, check=True)
    tick = controller_tick.controller_tick(man, ctl, user_pi)
    built = ca.external("controller_tick_pi_step", str(lib))
    args = [*_inputs(rng, tick, 50), np.tile([[2.5], [1.0]], 50)]
    for a, b in zip(tick.map(50)(*args), built.map(50)(*args), strict=True):
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12)


def test_codegen_cli_finds_an_entry_point_plug_in_and_the_users_arm(tmp_path):
    env = install_plugin(tmp_path, "my_tick_p", "ep-tick")
    (tmp_path / "arm.toml").write_text(
        '[sampling]\nperiod_s = { value = 0.002, unit = "s", source = "user", note = "500 Hz" }\n'
    )
    (tmp_path / "ctl.toml").write_text(
        '[method2]\nkp = { value = 3.0, unit = "bar/rad", source = "user", note = "stiffer" }\n'
    )
    out = tmp_path / "gen"
    cmd = [sys.executable, "-m", "pbsm.faces.cli", "codegen", "--out", str(out)]
    cmd += ["--model", str(tmp_path / "arm.toml"), "--controllers", str(tmp_path / "ctl.toml")]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "int controller_ep_tick_step(const casadi_real** arg" in (out / "pbsm_controllers.h").read_text()
    macros = _header_macros((out / controller_tick.LAYOUT_HEADER).read_text())
    assert macros["PBSM_TICK_PERIOD_S"] == "0.002" and macros["CONTROLLER_EP_TICK_SZ_STATE"] == "6"
    assert macros["CONTROLLER_METHOD2_PARAMS_DEFAULT"] == "{3.0, 2.0, 0.1, 0.4, 0.2, 0.002}"
    assert (out / "pbsm_plant.c").read_bytes() != (COMMITTED / "pbsm_plant.c").read_bytes()  # T = 2 ms


def test_codegen_cli_refuses_a_bad_parameter_file(tmp_path):
    bad = tmp_path / "arm.toml"
    bad.write_text('[sampling]\nperiod_s = { value = -1.0, unit = "s", source = "user", note = "bad" }\n')
    proc = run_pbsm("codegen", "--out", str(tmp_path / "gen"), "--model", str(bad))
    assert_one_line_error(proc, "sampling.period_s: value -1.0 is outside the allowed range")
    assert not (tmp_path / "gen").exists()
    assert_one_line_error(run_pbsm("codegen", "--controllers", str(tmp_path / "missing.toml")), "missing.toml")


def test_unknown_controller_is_a_clear_error(man, ctl):
    with pytest.raises(ValueError, match="controller 'nope' is not known"):
        controller_tick.controller_tick(man, ctl, "nope")


def test_layout_header_lists_the_given_controllers(man, ctl):
    text = controller_tick.layout_header(man, ctl, ["method2"])
    assert "CONTROLLER_METHOD2_PARAMS_DEFAULT {2.0, 2.0, 0.1, 0.4, 0.2, 0.001}" in text
    assert "CONTROLLER_METHOD1" not in text
