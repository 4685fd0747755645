"""flexjax.recovery: the recovered verdict and recovery time on made-up velocity records, the window
the simulated runs must hold, and the criteria's validation."""

import dataclasses

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
import pytest

import flexjax as fj
from flexjax import recovery

CFG = fj.MPCConfig.herdt()  # T = 0.1 s
P = fj.Params()  # t_step = 0.5 s: velocities averaged over 10 samples
CRIT = recovery.RecoveryCriteria(window_s=3.0, tol_mps=0.05)


def _verdict(dev_x, i0=10, failed=False):
    """Verdict of a pushed run whose x velocity deviates from the reference's by dev_x (K,)."""
    K = dev_x.shape[0]
    ref = np.tile([0.4, 0.0], (K, 1))
    vel = ref + np.stack([dev_x, np.zeros(K)], -1)
    rec, rt = recovery.verdict(vel, np.asarray(failed), ref, np.asarray(i0), P, CFG, CRIT)
    return bool(rec), float(rt)


def test_verdict_on_made_up_velocities():
    """Recovery time is when the averaged deviation returns within tol for good (a return that is
    left again does not count); a run that leaves the band by the window's end, that failed a sample,
    or was never pushed has not recovered (time inf)."""
    K, i0 = 60, 10  # the window is samples 10..40; K holds its averaging (window_complete)
    assert bool(recovery.window_complete(np.asarray(i0), K, P, CFG, CRIT))
    dev = np.zeros(K)
    dev[i0:i0 + 12] = 1.0  # a push that has died out by sample 22
    rec, rt = _verdict(dev, i0)
    # averaged over 10 samples (centred: samples j-5 .. j+4) it is >= 0.1 to sample 26 and 0 from 27 on
    assert rec and rt == pytest.approx((27 - i0) * CFG.T)
    dev2 = dev.copy()
    dev2[i0 + 20:i0 + 24] = 1.0  # leaves the band again at 30-33: the later return counts
    rec2, rt2 = _verdict(dev2, i0)
    assert rec2 and rt2 == pytest.approx((i0 + 24 + 5 - i0) * CFG.T)
    dev3 = dev.copy()
    dev3[i0 + 26:] = 1.0  # diverges again before the window's end (sample 40)
    assert _verdict(dev3, i0) == (False, np.inf)
    assert _verdict(dev, i0, failed=True) == (False, np.inf)
    assert _verdict(dev, i0=K) == (False, np.inf)  # the push step was never reached
    for late in (54, 57, K - 1):  # pushed too late for the record to hold the window: never recovered
        off = np.zeros(K)
        off[late:] = 1.0  # deviating from the push on: a window-end check that read a sample before the push
        # would see no deviation there and call the run recovered
        assert not bool(recovery.window_complete(np.asarray(late), K, P, CFG, CRIT))
        assert _verdict(off, late) == (False, np.inf), late


def test_runs_hold_the_whole_window():
    """`n_samples` leaves room for the window and its averaging after the nominal push sample, also
    when the nominal step is not a whole number of samples (0.55 s at T = 0.1 s: 6 samples); a push
    later than the room allows is reported as an incomplete window, not silently shortened."""
    crit = recovery.RecoveryCriteria()  # 6 s window, push at step 4
    for t_step in (0.5, 0.55, 0.45):
        p = P.replace(t_step=np.array(t_step))
        K = recovery.n_samples(t_step, CFG, crit)
        n_nom = int(round(t_step / CFG.T))
        for i0 in (crit.push_step * n_nom, (crit.push_step + 1) * n_nom):  # nominal, and one step late
            i_end, _ = recovery.window_end(np.asarray(i0), K, p, CFG, crit, np)
            assert i_end - i0 == 60 and bool(recovery.window_complete(np.asarray(i0), K, p, CFG, crit, np))
        assert not bool(recovery.window_complete(np.asarray(K - 40), K, p, CFG, crit, np))


@pytest.mark.parametrize("kw", [dict(window_s=0.0), dict(window_s=float("nan")), dict(tol_mps=-0.1),
                                dict(tol_mps=float("inf")), dict(push_step=-1), dict(push_step=2.5),
                                dict(push_step=True), dict(window_s="6"), dict(push_at_s=-0.1),
                                dict(push_at_s=float("nan")), dict(push_at_s=True)])
def test_criteria_refuse_bad_values(kw):
    with pytest.raises(fj.ConfigError):
        recovery.RecoveryCriteria(**kw)


def test_push_time_within_the_step():
    """`push_at_s` is a whole number of samples before the nominal step ends: sample k of the push
    step, where `push_index` finds it in a run's record, and the runs get k more samples; at 0 the
    push and the runs are the start-of-step ones."""
    assert recovery.push_sample(CFG, CRIT) == 0
    crit = recovery.RecoveryCriteria(window_s=3.0, push_at_s=0.3)
    assert recovery.push_sample(CFG, crit, 0.5) == 3
    assert recovery.n_samples(0.5, CFG, crit) == recovery.n_samples(0.5, CFG, CRIT) + 3
    push = recovery.push_of(np.array([0.1, 0.0]), CFG, crit)
    assert (int(push.step), int(push.k)) == (crit.push_step, 3)
    # a record of 3 steps of 5 samples: step 2's sample 3 is sample 13
    step_index, k = np.repeat(np.arange(3), 5), np.tile(np.arange(5), 3)
    fields = {f.name: None for f in dataclasses.fields(fj.Trajectory)}  # only what push_index reads
    ref = fj.Trajectory(**{**fields, "step_index": step_index, "k": k, "t": 0.1 * np.arange(15)})
    assert int(recovery.push_index(ref, 2, 3)) == 13 and int(recovery.push_index(ref, 2)) == 10
    assert int(recovery.push_index(ref, 3, 0)) == 15  # never reached: K
    with pytest.raises(fj.ConfigError, match="whole number of samples"):
        recovery.push_sample(CFG, recovery.RecoveryCriteria(push_at_s=0.25))
    with pytest.raises(fj.ConfigError, match="before the nominal step"):
        recovery.push_sample(CFG, recovery.RecoveryCriteria(push_at_s=0.5), 0.5)
