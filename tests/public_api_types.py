"""The public API as a user's code types it: every name of ``pbsm.__all__`` used as the README and
the documentation use it.

Not a test module (pytest does not collect it) and never run: ``make lint`` type-checks it with mypy
(``[tool.mypy]`` in ``pyproject.toml``), so that a public function without type hints, or hints that
disagree with what the README and the documentation show, fails the lint.
"""

from __future__ import annotations

import numpy as np

import pbsm
from pbsm.control.controllers import N_MODEL_ERROR, ControllerOutput


def parameters() -> tuple[pbsm.Manipulator, pbsm.Controllers, pbsm.Experiments]:
    man: pbsm.Manipulator = pbsm.load_manipulator()
    ctl: pbsm.Controllers = pbsm.load_controllers()
    exp: pbsm.Experiments = pbsm.load_experiments("models/experiments.toml")
    heavier: pbsm.Manipulator = pbsm.override(man, {"arm.link2.mass_kg": 0.6})
    sets: pbsm.ParameterSets = pbsm.apply_overrides({"method2.kp": 3.0}, man=heavier, ctl=ctl, exp=exp)
    rows: list[dict] = pbsm.provenance_table(sets.man)
    assert rows and pbsm.__version__
    return sets.man, sets.ctl, sets.exp


def experiments() -> float:
    man, ctl, exp = parameters()
    res: pbsm.Result = pbsm.run("step", "method2", gains={"kp": 3.0}, overrides={"plant.arm.link2.mass_kg": 0.6})
    rec: dict = pbsm.report(res)
    metrics: dict = pbsm.compute_metrics(res, exp)
    assert "step" in pbsm.EXPERIMENTS and rec["metrics"].keys() == metrics.keys()
    runs: dict = pbsm.run_all(man, ctl, exp, seed=1)
    ref: pbsm.Reference = pbsm.reference("circle", man, exp, period_s=5.0)
    gains = pbsm.get_controller("method2").parameters(ctl, man.sampling.period_s, {"kp": 3.0})
    again: pbsm.Result = pbsm.simulate(man, ctl, "method2", ref, gains, ctl.model_error.vector(0.5))
    batch: list = pbsm.simulate_batch(man, ctl, "method2", ref, gains, np.zeros((N_MODEL_ERROR, 2)), threads=2)
    return float(again.tip_error.mean()) + len(runs) + len(batch)


def own_references() -> pbsm.Result:
    ref = pbsm.Reference.from_tip_path(lambda t: [0.42 + 0.05 * np.sin(t), 0.08 + 0 * t], duration_s=6.0)
    joint = pbsm.Reference.from_joint_path(np.tile([0.9, -1.4], (100, 1)), velocity=np.zeros((100, 2)))
    assert len(joint) == 100
    return pbsm.run(ref, "method2", model_error={"torque_scale": [0.1, 0.04, 0.08, 0.02], "gravity_link1": -0.1})


def controllers() -> None:
    def pd(io: pbsm.ControllerIO) -> pbsm.ControllerOutput:
        dp = io.model.gravity_delta_p(io.q) + io.param("kp") * (io.q_d - io.q)
        return ControllerOutput(dp=dp, state_next=io.state)

    mine = pbsm.register(pbsm.Controller("my-pd", pd, state_size=0, param_names=("kp",), defaults=(2.0,)))
    found: pbsm.Controller = pbsm.get_controller("my-pd")
    names: tuple[str, ...] = pbsm.available_controllers()
    assert found is mine and "my-pd" in names and set(pbsm.PAPER_CONTROLLERS) <= set(pbsm.CONTROLLERS)
    pbsm.unregister("my-pd")
    model: type[pbsm.ControllerModel] = pbsm.ControllerModel
    assert model is not None


def law_and_analysis() -> None:
    man, ctl, _ = parameters()
    law = pbsm.PBSMC(200, 100, 10, 0.4, 10, 0.001, dim=2)
    f: np.ndarray = law.step([0.1, 0.0])
    law.reset()
    tick = pbsm.controller_tick(man, ctl, "method2")
    loop = pbsm.linearize(man, ctl, [0.9, -1.4], "method2")
    assert f.shape == (2,) and tick.name() and loop.nstates
