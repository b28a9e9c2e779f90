import pytest

from crackfill.errors import CrackfillError
from crackfill.fileio import ensure_dir, write_atomic


def test_write_atomic_replaces_whole_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "plan.json"
    target.write_text("old")
    write_atomic(target, "new text")
    assert target.read_text() == "new text"
    write_atomic(target, b"\x00bytes")
    assert target.read_bytes() == b"\x00bytes"
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"]


def test_write_atomic_names_the_missing_folder(tmp_path):
    with pytest.raises(CrackfillError, match=r"missing/x.json: folder .*missing does not exist"):
        write_atomic(tmp_path / "missing" / "x.json", "{}")


def test_ensure_dir_explains_why_it_cannot(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert ensure_dir(tmp_path / "a" / "b").is_dir()
    with pytest.raises(CrackfillError, match="cannot create the output folder"):
        ensure_dir(blocker / "sub")
