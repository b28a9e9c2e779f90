"""crackfill.sim.cache: helpers of equal pristine surfaces are built once and shared."""

import dataclasses

import numpy as np

from crackfill.pipeline import capture_pose
from crackfill.sim import camera, laser
from crackfill.sim.cache import ByContent, surface_key
from crackfill.sim.station import SimStation
from crackfill.station import load_station


def test_a_new_simulator_of_the_station_reuses_the_helpers_and_sees_the_same():
    station = load_station()
    first, second = (SimStation(station, rng=np.random.default_rng(4)) for _ in range(2))
    assert first.pristine is not second.pristine
    assert surface_key(first.pristine) == surface_key(second.pristine)
    frames = [sim.capture(capture_pose(station)) for sim in (first, second)]
    assert camera._rasters(first.pristine) is camera._rasters(second.pristine)
    assert laser._accel(first.pristine) is laser._accel(second.pristine)
    np.testing.assert_array_equal(frames[0].rgb, frames[1].rgb)
    np.testing.assert_array_equal(frames[0].depth, frames[1].depth)


def test_other_content_has_another_key_and_filled_surfaces_none():
    hf = SimStation(load_station(), rng=np.random.default_rng(0)).pristine
    z = hf.z.copy()
    z[100, 100] += 1e-6
    assert surface_key(dataclasses.replace(hf, z=z)) != surface_key(hf)
    assert surface_key(dataclasses.replace(hf, table_z=hf.table_z - 1e-3)) != surface_key(hf)
    assert surface_key(hf.with_fill(np.zeros(hf.z.shape))) is None


def test_by_content_keeps_the_last_values_built():
    built = []
    cache = ByContent(2)

    def build(v):
        return lambda: built.append(v) or v

    assert [cache.get(k, build(k)) for k in ("a", "b", "a", "c", "b", None, None)] == \
        ["a", "b", "a", "c", "b", None, None]
    assert built == ["a", "b", "c", "b", None, None]   # b was the oldest when c came


# ---- on disk ---------------------------------------------------------------------------------

def test_the_cache_folder_is_xdg_cache_home_when_absolute(monkeypatch, tmp_path):
    from pathlib import Path

    from crackfill.sim.cache import user_cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert user_cache_dir() == tmp_path / "crackfill"
    for value in ("relative/cache", ""):
        monkeypatch.setenv("XDG_CACHE_HOME", value)
        assert user_cache_dir() == Path.home() / ".cache" / "crackfill"


def test_disk_cached_builds_once_per_input_and_survives_damage(monkeypatch, tmp_path):
    from crackfill.sim.cache import disk_cached, user_cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    built = []

    def build(v):
        return lambda: built.append(v) or {"value": v, "array": np.arange(3.0) * v}

    first = disk_cached("test", ("a", 1), build(1))
    again = disk_cached("test", ("a", 1), build(99))
    other = disk_cached("test", ("a", 2), build(2))
    assert built == [1, 2] and again["value"] == 1 and other["value"] == 2
    np.testing.assert_array_equal(again["array"], first["array"])
    entries = sorted((user_cache_dir() / "test").iterdir())
    assert len(entries) == 2 and all(p.suffix == ".pickle" for p in entries)
    for entry in entries:
        entry.write_bytes(b"half a file")                 # damaged: built again, rewritten
    assert disk_cached("test", ("a", 1), build(1))["value"] == 1 and built == [1, 2, 1]
    assert disk_cached("test", ("a", 1), build(7))["value"] == 1 and built == [1, 2, 1]


def test_an_unwritable_cache_folder_keeps_nothing_and_still_gives_the_result(monkeypatch,
                                                                            tmp_path):
    from crackfill.sim.cache import disk_cached

    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
    assert disk_cached("test", (1,), lambda: 5) == 5
    assert disk_cached("test", (1,), lambda: 6) == 6          # nothing was kept


def test_the_calibrated_model_is_kept_per_plate_station_and_seed(monkeypatch, tmp_path):
    from crackfill.sim import calibration

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    station = load_station()
    calls = []
    real = calibration.calibrate_on_sim

    def counted(st, **kw):
        calls.append(kw["seed"])
        return real(st, **kw)

    monkeypatch.setattr(calibration, "calibrate_on_sim", counted)
    model = calibration.calibrated_model(station, seed=0)
    assert calibration.calibrated_model(station, seed=0) == model and calls == [0]
    assert model == real(station, seed=0).model               # the same figures exactly
    # another specimen on the station prints the same strips on the same plate: shared
    assert calibration.calibrated_model(load_station(None, specimen="y_branch"),
                                        seed=0) == model and calls == [0]
    calibration.calibrated_model(station, seed=1)
    assert calls == [0, 1]                                     # another seed: its own
