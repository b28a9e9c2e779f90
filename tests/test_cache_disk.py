"""crackfill.sim.cache on disk: mapped entries, the size bound, and what a new simulator reads
back (the pristine heightfield, the renderer's rasters and texture) against what it builds."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

from crackfill.pipeline import capture_pose
from crackfill.sim import cache, camera
from crackfill.sim.cache import disk_cached, surface_key, user_cache_dir
from crackfill.sim.specimen import load_specimen
from crackfill.sim.station import SimStation
from crackfill.station import load_station


@dataclasses.dataclass(frozen=True, eq=False)
class _Value:
    label: str
    scale: float
    a: np.ndarray
    b: np.ndarray
    rest: tuple


def _value(seed: int = 0) -> _Value:
    rng = np.random.default_rng(seed)
    return _Value(label="x", scale=0.25, a=rng.random((37, 41)).astype(np.float32),
                  b=np.asfortranarray(rng.integers(-5, 5, (6, 9)).astype(np.int16)),
                  rest=(np.zeros(0), rng.random(3) > 0.5, None, (1, 2.5)))


@pytest.fixture
def own_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    return tmp_path


def test_a_mapped_entry_reads_back_the_same_arrays_read_only(own_cache):
    built = []

    def build():
        built.append(1)
        return _value()

    first = disk_cached("test", ("v", 1), build, mapped=True)
    again = disk_cached("test", ("v", 1), lambda: pytest.fail("built again"), mapped=True)
    assert built == [1] and again is not first
    assert (again.label, again.scale, again.rest[2], again.rest[3]) == ("x", 0.25, None, (1, 2.5))
    for mine, theirs in ((again.a, first.a), (again.b, first.b), (again.rest[0], first.rest[0]),
                         (again.rest[1], first.rest[1])):
        assert mine.dtype == theirs.dtype and mine.shape == theirs.shape
        assert np.array_equal(mine, theirs)
        assert not mine.flags.writeable                   # a view of the mapped file
    assert again.b.flags.f_contiguous
    assert again.a.ctypes.data % 64 == 0                  # aligned in the file
    with pytest.raises(ValueError):
        again.a[0, 0] = 1.0
    entries = list((user_cache_dir() / "test").iterdir())
    assert [p.suffix for p in entries] == [".mapped"]


@pytest.mark.parametrize("damage", [b"", b"crackfl1", b"not an entry at all", "cut"])
def test_a_damaged_mapped_entry_is_built_again(own_cache, damage):
    disk_cached("test", ("v", 2), _value, mapped=True)
    (path,) = (user_cache_dir() / "test").iterdir()
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 100] if damage == "cut" else damage)
    value = disk_cached("test", ("v", 2), lambda: _value(5), mapped=True)
    assert np.array_equal(value.a, _value(5).a)          # built again ...
    again = disk_cached("test", ("v", 2), lambda: pytest.fail("built again"), mapped=True)
    assert np.array_equal(again.a, _value(5).a)          # ... and kept


def test_the_folder_keeps_the_most_recently_used_entries_within_its_budget(own_cache,
                                                                         monkeypatch):
    size = len(np.zeros(10_000).tobytes())
    monkeypatch.setattr(cache, "DISK_BUDGET", int(3.5 * size))
    folder = user_cache_dir() / "test"
    past = time.time() - 1000
    for i in range(3):                                    # 0 oldest, 2 newest
        before = set(folder.iterdir()) if folder.exists() else set()
        disk_cached("test", (i,), lambda i=i: np.full(10_000, float(i)), mapped=True)
        (path,) = set(folder.iterdir()) - before
        os.utime(path, (past + 10 * i, past + 10 * i))
    disk_cached("test", (0,), lambda: pytest.fail("0 was kept"), mapped=True)   # 0 used now
    disk_cached("test", (3,), lambda: np.full(10_000, 3.0), mapped=True)        # over budget
    assert len(list(folder.iterdir())) == 3
    kept = {float(disk_cached("test", (i,), lambda: np.full(1, -1.0), mapped=True)[0])
            for i in (0, 2, 3)}
    assert kept == {0.0, 2.0, 3.0}
    # 1 was the least recently used: it went (and is built again on asking)
    assert float(disk_cached("test", (1,), lambda: np.full(1, -1.0), mapped=True)[0]) == -1.0


def test_evict_leaves_what_fits_and_clears_old_half_written_files(tmp_path):
    root = tmp_path / "crackfill"
    (root / "a").mkdir(parents=True)
    (root / "b").mkdir()
    now = time.time()
    files = {}
    for i, (folder, age) in enumerate((("a", 50), ("b", 40), ("a", 30), ("b", 20))):
        files[i] = root / folder / f"{i}.mapped"
        files[i].write_bytes(bytes(1000))
        os.utime(files[i], (now - age, now - age))
    stale = root / "a" / ".tmp-old.mapped"
    stale.write_bytes(bytes(10))
    os.utime(stale, (now - 7200, now - 7200))
    fresh = root / "b" / ".tmp-new.mapped"
    fresh.write_bytes(bytes(10))
    cache._evict(root, 3000, keep=files[0])
    assert [i for i in files if files[i].exists()] == [0, 2, 3]   # 1 oldest but for the kept
    assert not stale.exists() and fresh.exists()                 # a writer may be at work


def test_a_new_specimen_reads_its_heightfield_from_disk(own_cache, monkeypatch):
    first = load_specimen("straight_horizontal").heightfield(cell=2e-4)   # built, kept

    def fail(*args):
        raise AssertionError("built again")

    second_specimen = load_specimen("straight_horizontal")
    monkeypatch.setattr(second_specimen, "_build_heightfield", fail)
    second = second_specimen.heightfield(cell=2e-4)
    assert type(second) is type(first) and second is not first
    for name in ("z", "crack", "s"):
        mine, theirs = getattr(second, name), getattr(first, name)
        assert mine.dtype == theirs.dtype and np.array_equal(mine, theirs)
        assert not mine.flags.writeable
    assert (second.x0, second.y0, second.cell, second.table_z, second.fill) == \
        (first.x0, first.y0, first.cell, first.table_z, None)
    fresh = load_specimen("straight_horizontal")._build_heightfield(2e-4, 0.03)
    assert surface_key(second) == surface_key(fresh)      # the key it came with is its own
    # another grid, another specimen: their own entries
    other_grid = load_specimen("straight_horizontal").heightfield(cell=3e-4)
    assert other_grid.shape != first.shape
    other = load_specimen("y_branch").heightfield(cell=2e-4)
    assert not np.array_equal(other.crack >= 0, first.crack >= 0)
    assert len(list((user_cache_dir() / "heightfield").iterdir())) == 3


def _as_a_new_process(monkeypatch):
    """Nothing the renderer built kept in memory: only what the disk keeps."""
    for by_content in (camera._RASTERS_BY_CONTENT, camera._TEXTURES_BY_CONTENT):
        monkeypatch.setattr(by_content, "_values", type(by_content._values)())
    monkeypatch.setattr(camera, "_RASTERS", type(camera._RASTERS)())
    monkeypatch.setattr(camera, "_TEXTURES", type(camera._TEXTURES)())
    monkeypatch.setattr(camera, "_TABLE_TEXTURE", {})


def test_a_new_process_renders_the_same_frame_from_the_disk_cache(own_cache, monkeypatch):
    station = load_station()
    _as_a_new_process(monkeypatch)                       # built here, kept on disk
    before = SimStation(station, rng=np.random.default_rng(1)).capture(capture_pose(station))
    _as_a_new_process(monkeypatch)

    def fail(*args):
        raise AssertionError("built again")

    monkeypatch.setattr(camera, "_build_rasters", fail)
    monkeypatch.setattr(camera, "_build_texture", fail)
    monkeypatch.setattr(camera, "_build_table_texture", fail)
    sim = SimStation(station, rng=np.random.default_rng(1))
    after = sim.capture(capture_pose(station))
    np.testing.assert_array_equal(after.rgb, before.rgb)
    np.testing.assert_array_equal(after.depth, before.depth)
    assert not camera._rasters(sim.pristine).z.flags.writeable
    kinds = sorted(p.name for p in user_cache_dir().iterdir())
    assert kinds == ["heightfield", "rasters", "table-texture", "texture"]
