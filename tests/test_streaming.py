"""Batches and sweeps: threaded batches are the single runs, per-run seeds, the sweep's record."""

import numpy as np
import pytest

from pbsm.control import controllers
from pbsm.control.controllers import N_MODEL_ERROR
from pbsm.faces import cli
from pbsm.scenarios import experiments, simulate, sweep


def test_threaded_batch_is_the_single_runs_bit_for_bit(man, ctl, exp):
    spec = controllers.CONTROLLERS["method2"]
    gains = controllers.controller_gains(spec, ctl, man.sampling.period_s)
    mus = sweep.run_model_errors(ctl, 3, 7)
    ref = experiments.reference("circle", man, exp).head(1700)  # not whole chunks: padded
    batch = simulate.simulate_batch(man, ctl, spec, ref, gains, mus, threads=2)
    assert len(batch) == 3
    for b, res in enumerate(batch):
        single = simulate.simulate(man, ctl, spec, ref, gains, mus[:, b])
        for name in ("q", "dq", "p", "r", "dr", "dp_cmd", "p_ref", "f_law", "saturated", "f_tip"):
            assert np.array_equal(getattr(res, name), getattr(single, name)), name
        assert res.q.shape == (1700, 2)
        assert res.meta["mu"] == mus[:, b].tolist()
    assert not np.array_equal(batch[0].q, batch[1].q)  # the runs differ


@pytest.mark.parametrize("threads", [1, 2])
def test_a_reduced_batch_is_the_runs_reduced_in_one_runs_memory(man, ctl, exp, threads):
    spec = controllers.CONTROLLERS["method2"]
    gains = controllers.controller_gains(spec, ctl, man.sampling.period_s)
    mus = sweep.run_model_errors(ctl, 5, 2)
    ref = experiments.reference("circle", man, exp).head(2300)
    full = simulate.simulate_batch(man, ctl, spec, ref, gains, mus, threads=threads)
    kept = simulate.simulate_batch(
        man, ctl, spec, ref, gains, mus, threads=threads, reduce=lambda r: (r.q[-1].copy(), float(r.tip_error.max()))
    )
    for res, (q_end, worst) in zip(full, kept, strict=True):
        assert np.array_equal(res.q[-1], q_end) and worst == float(res.tip_error.max())
    with pytest.raises(ValueError, match=r"returned dict whose \['tip'\] shares the run's memory"):
        simulate.simulate_batch(man, ctl, spec, ref, gains, mus[:, :2], reduce=lambda r: {"tip": r.r})
    with pytest.raises(ValueError, match=r"returned Result whose .t|returned Result whose .q"):
        simulate.simulate_batch(man, ctl, spec, ref, gains, mus[:, :2], reduce=lambda r: r)

    # a batch inside another's reduce (same length, same thread) gets arrays of its own
    def nested(r):
        inner = simulate.simulate_batch(man, ctl, spec, ref, gains, mus[:, 4:5], reduce=lambda s: s.q[-1].copy())
        return r.q[-1].copy(), inner[0]

    both = simulate.simulate_batch(man, ctl, spec, ref, gains, mus[:, :2], reduce=nested)
    for b in range(2):
        assert np.array_equal(both[b][0], full[b].q[-1]) and np.array_equal(both[b][1], full[4].q[-1])
    with pytest.raises(ValueError, match="reduce 3 is not allowed"):
        simulate.simulate_batch(man, ctl, spec, ref, gains, mus[:, :2], reduce=3)


def test_run_i_is_the_same_whatever_the_number_of_runs(ctl):
    five = sweep.run_model_errors(ctl, 5, 3)
    assert np.array_equal(sweep.run_model_errors(ctl, 2, 3), five[:, :2])
    assert not np.array_equal(sweep.run_model_errors(ctl, 2, 4), five[:, :2])
    assert five.shape == (N_MODEL_ERROR, 5) and np.all(five[:, 0] != five[:, 1])


def test_sweep_records_each_run_and_extends(man, ctl, exp, monkeypatch):
    monkeypatch.setattr(sweep, "BATCH_RUNS", 2)  # three runs: a full batch and a partial one
    calls = []
    three = sweep.model_error_sweep("method2", runs=3, seed=1, man=man, ctl=ctl, exp=exp, progress=calls.append)
    two = sweep.model_error_sweep("method2", runs=2, seed=1, man=man, ctl=ctl, exp=exp, threads=1)
    assert calls == [2, 1] * len(sweep.SWEEP_EXPERIMENTS)
    assert three["per_run"]["model_error"][:2] == two["per_run"]["model_error"]
    assert np.array_equal(np.array(three["per_run"]["model_error"]).T, sweep.run_model_errors(ctl, 3, 1))
    assert len(three["model_error_names"]) == N_MODEL_ERROR
    for name in sweep.SWEEP_EXPERIMENTS:
        for key in ("rms_error_mm", "peak_tip_speed_m_s"):
            assert three["per_run"][name][key][:2] == two["per_run"][name][key]
            assert len(three["per_run"][name][key]) == 3
    with pytest.raises(ValueError, match="threads 0"):
        sweep.model_error_sweep("method2", runs=1, threads=0)


@pytest.mark.parametrize("bad", ["0", "x", "-1"])
def test_sweep_refuses_bad_threads(bad, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["sweep", "model-error", "--controller", "method2", "--threads", bad])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "threads" in err
