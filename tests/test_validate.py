import numpy as np
import pytest

from crackfill.refine import RefinedStroke
from crackfill.sensors import LaserProfile
from crackfill.validate import fill_errors

X = np.linspace(-0.05, 0.05, 1024)
STANDOFF = 0.31


def profile(depth=0.0, width=0.012):
    """Surface at mid-range with a V of ``depth`` (m; negative: a bead above) at x = 0."""
    z = STANDOFF + depth * np.clip(1 - np.abs(X) / (width / 2), 0, None)
    return LaserProfile(x=X, z=z, T_base_flange=np.eye(4))


def stroke(n, area):
    P = np.zeros((n, 3))
    P[:, 0] = np.arange(n) * 0.005
    return RefinedStroke(P, P.copy(), np.tile([0, 0, 1.0], (n, 1)), np.full(n, area),
                         np.full(n, 0.012), np.full(n, 0.009), np.ones(n, bool), ("",) * n, 0)


def test_fill_error_is_the_remaining_section_over_the_crack_section():
    pre = 0.009 * 0.012 / 2
    post = [profile(), profile(0.003), profile(-0.0018), profile(0.009)]
    errors = fill_errors([stroke(4, pre)], [post])
    np.testing.assert_allclose(errors.eps, [0.0, 1 / 3, 0.2, 1.0], atol=0.01)
    np.testing.assert_allclose(errors.eps_signed, [0.0, -1 / 3, 0.2, -1.0], atol=0.01)
    summary = errors.summary()
    assert summary["n_points"] == 4 and summary["n_failed"] == 0
    assert summary["eps_mean"] == pytest.approx(np.mean(errors.eps))
    assert summary["eps_median"] == pytest.approx(np.median(errors.eps))


def test_a_failed_rescan_is_left_out_and_counted():
    pre = 5e-5
    empty = LaserProfile(x=X, z=np.full_like(X, np.nan), T_base_flange=np.eye(4))
    errors = fill_errors([stroke(2, pre)], [[profile(), empty]])
    assert errors.measured.tolist() == [True, False]
    assert errors.reasons[1].startswith("no valid points")
    assert errors.summary()["n_failed"] == 1
    assert errors.summary()["eps_mean"] == pytest.approx(0.0, abs=1e-9)


def test_a_residual_below_the_analysis_threshold_still_counts():
    pre = 0.009 * 0.012 / 2
    shallow = profile(3e-5)             # a 0.03 mm dip: "flat" to the analysis
    errors = fill_errors([stroke(1, pre)], [[shallow]])
    assert errors.reasons == ("flat profile",)
    assert errors.post_below[0] == pytest.approx(3e-5 * 0.012 / 2, rel=0.05)
    assert errors.eps_signed[0] < 0


def test_an_open_groove_beside_a_level_crack_is_not_the_crack():
    # a branch's line near its node also crosses the main crack, still open 25 mm along the
    # line: once the branch is level that groove is the only feature on the line
    pre = 0.009 * 0.012 / 2
    z = STANDOFF + 0.006 * np.clip(1 - np.abs(X - 0.025) / 0.006, 0, None)
    beside = LaserProfile(x=X, z=z, T_base_flange=np.eye(4))
    errors = fill_errors([stroke(2, pre)], [[beside, profile(0.003)]])
    assert errors.eps[0] == pytest.approx(0.0, abs=0.01)
    assert errors.centre[0] == 0.0                     # the level crack, at the point
    assert errors.eps[1] == pytest.approx(1 / 3, abs=0.01)
    assert abs(errors.centre[1]) < 1e-3
