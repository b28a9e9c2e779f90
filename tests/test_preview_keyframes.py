"""crackfill.preview's joint keyframes: solved along the path at once (track_path), or key by
key where the path is refused, to the same joints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crackfill import kinematics
from crackfill.errors import CrackfillError
from crackfill.preview import KEY_TOL_M, build_scene
from crackfill.station import load_station

GOLDEN = Path(__file__).parent / "golden"


@pytest.fixture(scope="module")
def station():
    return load_station(None)


@pytest.mark.parametrize("name", ["y_branch.script", "multi_pass.script"])
def test_keys_along_the_path_are_the_keys_solved_one_by_one(station, monkeypatch, name):
    text = (GOLDEN / name).read_text(encoding="utf-8")
    batched = build_scene(text, station=station, filename=name)
    calls = []

    def refuse(*args, **kwargs):
        calls.append(1)
        raise CrackfillError("the arm would change configuration here")

    monkeypatch.setattr(kinematics, "track_path", refuse)
    one_by_one = build_scene(text, station=station, filename=name)
    assert calls == [1]                                   # refused, then key by key
    np.testing.assert_array_equal(batched.t_keys, one_by_one.t_keys)
    np.testing.assert_allclose(batched.q_keys, one_by_one.q_keys, rtol=0, atol=1e-8)
    assert batched.key_error_m <= KEY_TOL_M and one_by_one.key_error_m <= KEY_TOL_M
    # the keys continue from one another: no joint jumps between neighbours
    assert np.abs(np.diff(batched.q_keys, axis=0)).max() < kinematics.JOINT_STEP_MAX
