import numpy as np

from flexjax.phases import schedule


def test_nominal_schedule_at_step_start():
    s = schedule(0, 5, 1, 16, 3)
    foot = np.asarray(s.foot)
    np.testing.assert_array_equal(foot, [0] * 5 + [1] * 5 + [2] * 5 + [3])
    dbl = np.asarray(s.double)
    np.testing.assert_array_equal(np.flatnonzero(dbl), [0, 5, 10, 15])
    np.testing.assert_array_equal(np.asarray(s.landing), [5, 10, 15])


def test_mid_step_and_shortened_step():
    s = schedule(3, 5, 1, 16, 3)  # 2 samples left in the current step
    assert np.asarray(s.foot)[:2].tolist() == [0, 0] and np.asarray(s.foot)[2] == 1
    np.testing.assert_array_equal(np.asarray(s.landing), [2, 7, 12])
    # the step was shortened below the samples already spent: it ends after this sample
    s = schedule(4, 3, 1, 16, 3)
    np.testing.assert_array_equal(np.asarray(s.landing), [1, 4, 7])
    assert not bool(np.asarray(s.double)[0])


def test_beyond_last_foot_stays_single_support():
    s = schedule(0, 3, 1, 16, 3)
    foot, dbl = np.asarray(s.foot), np.asarray(s.double)
    assert foot.max() == 3
    assert not dbl[12:].any()  # after f_3's double support: single support on f_3
    assert dbl[9]
