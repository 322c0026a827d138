"""write_text_atomic: the file is replaced whole, and a write that dies halfway leaves the old file as it was."""
import pathlib

import pytest

from p2p_mjx.fileio import write_text_atomic


def test_replaces_the_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "metrics.json"
    p.write_text("old")
    assert write_text_atomic(p, '{"a": 1}\n') == p
    assert p.read_text() == '{"a": 1}\n'
    assert sorted(x.name for x in tmp_path.iterdir()) == ["metrics.json"]


def test_a_write_that_dies_halfway_keeps_the_old_file(tmp_path, monkeypatch):
    """The disk fills after half the text: whatever file was being written holds that half, and the
    target must still read "old" (a direct write to it would leave the half there)."""
    def half_then_fail(self, text, *a, **k):
        with open(self, "w") as f:
            f.write(text[: len(text) // 2])
        raise OSError(28, "No space left on device")
    p = tmp_path / "table.md"
    p.write_text("old")
    monkeypatch.setattr(pathlib.Path, "write_text", half_then_fail)
    with pytest.raises(OSError):
        write_text_atomic(p, "new table\n")
    assert p.read_text() == "old"
