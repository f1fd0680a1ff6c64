"""pbsm: symbolic modelling and proxy-based sliding mode control of arms driven by pneumatic muscles.

The first subject is the 2-DOF arm of *Proxy-Based Sliding Mode Control of a Manipulator Actuated
by Pleated Pneumatic Artificial Muscles*, simulated from physics with CasADi: the parameter files
(:func:`load_manipulator`, :func:`load_controllers`, :func:`load_experiments`), the paper's
experiments (:func:`run`), the closed loop on any reference (:func:`pbsm.scenarios.simulate.simulate`,
:func:`simulate_batch`), its time series
(:class:`Result`, saved and loaded as netCDF with :meth:`Result.to_netcdf` and :meth:`Result.from_netcdf`,
its provenance in ``Result.meta["provenance"]``: :mod:`pbsm.scenarios.provenance`), the law
(:class:`PBSMC`) and the controllers, the paper's four and a user's (:class:`Controller`, :func:`register`,
:func:`get_controller`).  The modules are layered as
``pbsm.physics`` (the symbolic arm, muscles and pneumatics), ``pbsm.control`` (the law and the
controllers), ``pbsm.scenarios`` (references, the closed loop, metrics, experiments, studies) and
``pbsm.faces`` (plots, reports, code generation, the command line), over ``pbsm.params``.

Examples
--------
>>> import pbsm
>>> res = pbsm.run("step", "method2")                                   # doctest: +SKIP
>>> res.t.shape, res.q.shape                                            # doctest: +SKIP
((11000,), (11000, 2))
"""

import importlib

TYPE_CHECKING = False  # typing.TYPE_CHECKING without importing typing at start-up (PEP 781)

if TYPE_CHECKING:  # what a type checker sees of the public names, which load on first use (_WHERE)
    from pbsm.control.controller_tick import controller_tick
    from pbsm.control.controllers import (
        CONTROLLERS,
        PAPER_CONTROLLERS,
        Controller,
        ControllerIO,
        ControllerModel,
        ControllerOutput,
        available_controllers,
        get_controller,
        register,
        unregister,
    )
    from pbsm.control.pbsmc import PBSMC
    from pbsm.identification.fit import Fit, identifiable, identified_toml, identify
    from pbsm.identification.logs import Log, read_log
    from pbsm.params import (
        Controllers,
        Experiments,
        Manipulator,
        ParameterSets,
        apply_overrides,
        load_controllers,
        load_experiments,
        load_identification,
        load_manipulator,
        override,
        provenance_table,
    )
    from pbsm.scenarios.experiments import EXPERIMENTS, compute_metrics, reference, report, run, run_all
    from pbsm.scenarios.linearize import linearize
    from pbsm.scenarios.simulate import Result, simulate, simulate_batch
    from pbsm.scenarios.trajectories import Reference

_WHERE = {
    "controller_tick": "pbsm.control.controller_tick",
    **dict.fromkeys(
        (
            "CONTROLLERS",
            "PAPER_CONTROLLERS",
            "Controller",
            "ControllerIO",
            "ControllerModel",
            "ControllerOutput",
            "available_controllers",
            "get_controller",
            "register",
            "unregister",
        ),
        "pbsm.control.controllers",
    ),
    "PBSMC": "pbsm.control.pbsmc",
    **dict.fromkeys(
        (
            "Controllers",
            "Experiments",
            "Manipulator",
            "ParameterSets",
            "apply_overrides",
            "load_controllers",
            "load_experiments",
            "load_manipulator",
            "override",
            "provenance_table",
        ),
        "pbsm.params",
    ),
    **dict.fromkeys(
        ("EXPERIMENTS", "compute_metrics", "reference", "report", "run", "run_all"), "pbsm.scenarios.experiments"
    ),
    "linearize": "pbsm.scenarios.linearize",
    **dict.fromkeys(("Result", "simulate", "simulate_batch"), "pbsm.scenarios.simulate"),
    "Reference": "pbsm.scenarios.trajectories",
    **dict.fromkeys(("Log", "read_log"), "pbsm.identification.logs"),
    **dict.fromkeys(("Fit", "identify", "identifiable", "identified_toml"), "pbsm.identification.fit"),
    "load_identification": "pbsm.params",
}
"""Where each public name lives: imported on first use (``import pbsm`` itself loads nothing heavy, so
the ``pbsm`` command answers Ctrl-C and bad arguments before CasADi is loaded)."""


_SUBPACKAGES = (
    "params",
    "compile",
    "layout",
    "parametric",
    "atomic",
    "physics",
    "control",
    "scenarios",
    "synthesis",
    "identification",
    "faces",
)
"""The modules and subpackages of ``pbsm``, imported on first use as attributes (``pbsm.params``)."""


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        return importlib.import_module(f"pbsm.{name}")
    if name not in _WHERE:
        raise AttributeError(f"module 'pbsm' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted({*globals(), *_WHERE, *_SUBPACKAGES})


__version__ = "0.2.0"

__all__ = [
    "__version__",
    # parameters
    "Manipulator",
    "Controllers",
    "Experiments",
    "ParameterSets",
    "load_manipulator",
    "load_controllers",
    "load_experiments",
    "override",
    "apply_overrides",
    "provenance_table",
    # experiments and simulation
    "EXPERIMENTS",
    "run",
    "run_all",
    "report",
    "compute_metrics",
    "reference",
    "Reference",
    "simulate",
    "simulate_batch",
    "linearize",
    "Result",
    # the law and the controllers
    "PBSMC",
    "Controller",
    "ControllerIO",
    "ControllerOutput",
    "ControllerModel",
    "CONTROLLERS",
    "PAPER_CONTROLLERS",
    "register",
    "unregister",
    "get_controller",
    "available_controllers",
    "controller_tick",
    # identification
    "Log",
    "read_log",
    "Fit",
    "identify",
    "identifiable",
    "identified_toml",
    "load_identification",
]
