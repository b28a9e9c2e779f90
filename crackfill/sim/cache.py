"""What the simulator makes that is the same every time: kept in memory and on disk.

In memory: what the simulator builds from a surface, shared by surfaces of equal content.

Every :class:`~crackfill.sim.station.SimStation` builds its own pristine heightfield, so the
renderer's and the laser's helper data, cached per heightfield object, were built again for
every simulator of the same station and specimen (the bench makes one per run). Here a
pristine heightfield (no filler) gets a content key: a BLAKE2b digest of its grid, heights,
crack map and table level; helpers built from equal content are equal, so they are kept
under that key (a few, least recently used first out) and a new simulator of the same
specimen reuses them. Surfaces with filler are different after every deposition and are not
keyed (hashing them would cost more than it saves).

On disk (:func:`disk_cached`), in the user's cache folder (``$XDG_CACHE_HOME/crackfill``, by
default ``~/.cache/crackfill``; safe to delete at any time): results of whole simulated jobs,
such as the extrusion model a calibration on the simulated plate gives (pickled), and what a
new simulator of a station builds before its first frame, the same in every run: the
specimen's pristine heightfield (:meth:`~crackfill.sim.specimen.Specimen.heightfield`, 54 MB
on the default grid, 1 s to build), the renderer's rasters (168 MB, 0.5 s), texture (22 MB,
0.15 s) and table texture (4 MB, 0.3 s). Those are kept ``mapped``: their arrays are written
apart from the pickle, each aligned in the file, and read back as read-only views of the
file mapped into memory (no copy; the pages come from the system's file cache as they are
touched), in milliseconds.

A result is keyed by everything it is made from: the job's inputs (the station, the files it
reads, the seed; a surface's content key), crackfill's own code and templates, and the
versions of Python and of the numerical libraries, so a changed input, a new commit or an
upgrade never reads an old result. A folder that cannot be written only means nothing is
kept; an entry that cannot be read is built again.

The folder is bounded: after each write the entries least recently used (each read touches
its file's time) are deleted until all of them together hold at most :data:`DISK_BUDGET`
bytes (1 GiB: the default station's mapped entries are 250 MB, so a few specimens' worth
stay). Deleting an entry another process has mapped is safe: its pages live until that
process lets them go.
"""

from __future__ import annotations

import functools
import hashlib
import mmap
import os
import pickle
import sys
import tempfile
import time
import weakref
from collections import OrderedDict
from pathlib import Path

import numpy as np

__all__ = ["surface_key", "adopt_key", "ByContent", "user_cache_dir", "disk_cached",
           "DISK_BUDGET"]

#: Bytes the cache folder may hold; beyond it the least recently used entries go.
DISK_BUDGET = 1 << 30

_KEYS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def surface_key(hf) -> bytes | None:
    """Digest of a pristine heightfield's content (None for one with filler, or one that
    cannot be weakly referenced); computed once per object."""
    if getattr(hf, "fill", None) is not None:
        return None
    try:
        key = _KEYS.get(hf)
    except TypeError:
        return None
    if key is None:
        digest = hashlib.blake2b(digest_size=20)
        digest.update(np.array([hf.x0, hf.y0, hf.cell, hf.table_z], dtype=np.float64).tobytes())
        for array in (hf.z, hf.crack):
            array = np.ascontiguousarray(array)
            digest.update(f"{array.dtype.str}{array.shape}".encode())
            digest.update(array.tobytes())
        key = digest.digest()
        _KEYS[hf] = key
    return key


def adopt_key(hf, key: bytes) -> None:
    """Record ``key`` as the content key of ``hf``: the :func:`surface_key` it was stored
    with (a heightfield read back from the disk cache), so its content is not hashed again."""
    _KEYS[hf] = key


class ByContent:
    """The last ``size`` values built, by content key (see :func:`surface_key`); with
    ``disk``, a value missing here is also looked for (and kept) in the disk cache under that
    kind, mapped (:func:`disk_cached`)."""

    def __init__(self, size: int = 3, *, disk: str | None = None):
        self.size = size
        self.disk = disk
        self._values: OrderedDict = OrderedDict()

    def get(self, key, build):
        """The value kept under ``key``, or ``build()`` kept there (``key`` None: built,
        not kept)."""
        if key is None:
            return build()
        if key in self._values:
            self._values.move_to_end(key)
            return self._values[key]
        if self.disk is not None:
            value = disk_cached(self.disk, (key,), build, mapped=True)
        else:
            value = build()
        self._values[key] = value
        while len(self._values) > self.size:
            self._values.popitem(last=False)
        return value


def user_cache_dir() -> Path:
    """crackfill's folder in the user's cache: ``$XDG_CACHE_HOME/crackfill`` when that is an
    absolute path (the XDG rule), else ``~/.cache/crackfill``."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    root = Path(base) if base and os.path.isabs(base) else Path.home() / ".cache"
    return root / "crackfill"


@functools.lru_cache(maxsize=1)
def _code_digest() -> bytes:
    """crackfill's source and templates, and the versions of what computes with them."""
    import cv2
    import scipy

    from crackfill import resources

    digest = hashlib.blake2b(digest_size=20)
    digest.update(f"{sys.version}|numpy {np.__version__}|scipy {scipy.__version__}|"
                  f"opencv {cv2.__version__}".encode())
    package = Path(__file__).resolve().parents[1]
    for root in (package, resources.templates_dir()):
        for path in sorted(p for p in root.rglob("*") if p.is_file()
                           and p.suffix in (".py", ".jinja", ".j2", ".script", ".json", ".onnx")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.digest()


def disk_cached(kind: str, inputs: tuple, build, *, mapped: bool = False):
    """``build()``, or what it gave before for the same ``inputs`` (a picklable tuple of
    everything the result depends on besides crackfill's code), kept in
    ``user_cache_dir()/kind/``. An unreadable entry is built again; one that cannot be
    written is not kept. ``mapped``: the result's arrays come back as read-only views of
    the file mapped into memory (module doc), for results of many megabytes."""
    digest = hashlib.blake2b(_code_digest(), digest_size=20)
    digest.update(pickle.dumps(inputs, protocol=4))
    path = user_cache_dir() / kind / f"{digest.hexdigest()}{'.mapped' if mapped else '.pickle'}"
    try:
        value = _read_mapped(path) if mapped else _read_pickle(path)
    except FileNotFoundError:
        pass
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError,
            IndexError, TypeError, ValueError):
        pass                                     # damaged or from elsewhere: build again
    else:
        _touch(path)
        return value
    value = build()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
        try:
            with os.fdopen(fd, "wb") as f:
                if mapped:
                    _write_mapped(f, value)
                else:
                    pickle.dump(value, f, protocol=4)
            os.replace(tmp, path)                # readers never see half a file
        except BaseException:
            os.unlink(tmp)
            raise
        _evict(user_cache_dir(), DISK_BUDGET, keep=path)
    except OSError:
        pass                                     # a read-only or full disk: not kept
    return value


def _read_pickle(path: Path):
    with open(path, "rb") as f:
        return pickle.load(f)


# A mapped entry: _MAGIC, the header's length (8 bytes, little-endian), the header (a pickle
# of the value's pickle, protocol 5, with its arrays left out, and the offset and length of
# each array's bytes from the end of the header rounded up to _ALIGN), then the arrays'
# bytes, each at an offset that is a multiple of _ALIGN.
_MAGIC = b"crackfl1"
_ALIGN = 64


def _write_mapped(f, value) -> None:
    buffers: list = []
    payload = pickle.dumps(value, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    places, at = [], 0
    for raw in raws:
        places.append((at, raw.nbytes))
        at = _aligned(at + raw.nbytes)
    header = pickle.dumps((payload, places), protocol=4)
    head = _MAGIC + len(header).to_bytes(8, "little") + header
    f.write(head + bytes(_aligned(len(head)) - len(head)))
    for (offset, n), raw in zip(places, raws):
        f.write(raw)
        f.write(bytes(_aligned(offset + n) - offset - n))


def _aligned(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def _read_mapped(path: Path):
    with open(path, "rb") as f:
        mapping = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    view = memoryview(mapping)                   # read-only: so are the arrays on it
    if bytes(view[:len(_MAGIC)]) != _MAGIC:
        raise ValueError(f"{path}: not a mapped cache entry")
    start = len(_MAGIC) + 8
    n = int.from_bytes(view[len(_MAGIC):start], "little")
    payload, places = pickle.loads(view[start:start + n])
    data = _aligned(start + n)
    if any(data + offset + size > len(view) for offset, size in places):
        raise ValueError(f"{path}: cut short")
    return pickle.loads(payload, buffers=[view[data + o:data + o + size] for o, size in places])


def _touch(path: Path) -> None:
    """Mark an entry as used now (eviction goes by the files' times)."""
    try:
        os.utime(path)
    except OSError:
        pass


def _evict(root: Path, budget: int, *, keep: Path | None = None) -> None:
    """Delete the least recently used entries under ``root`` until the rest hold at most
    ``budget`` bytes (``keep`` stays); half-written files older than an hour go too."""
    entries, total, now = [], 0, time.time()
    for folder in root.iterdir():
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            try:
                stat = path.stat()
            except OSError:
                continue                         # deleted by another process meanwhile
            if path.name.startswith(".tmp-"):
                if now - stat.st_mtime > 3600:   # left by a writer that died
                    _unlink(path)
                continue
            entries.append((stat.st_mtime, path, stat.st_size))
            total += stat.st_size
    for _, path, size in sorted(entries):
        if total <= budget:
            break
        if path != keep:
            _unlink(path)
            total -= size


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass
