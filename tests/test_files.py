import os
import stat

import pytest

from manipforce_lite.files import FILE_MODE, write_bytes_atomic, write_json_atomic


def test_atomic_writes_have_the_mode_open_gives_and_leave_nothing_behind(tmp_path):
    umask = os.umask(0)
    os.umask(umask)
    path = write_json_atomic(tmp_path / "a" / "b.json", {"x": 1})
    assert path.read_text() == '{\n  "x": 1\n}\n'
    assert stat.S_IMODE(path.stat().st_mode) == FILE_MODE == 0o666 & ~umask  # not mkstemp's private 0o600
    write_bytes_atomic(path, b"again")
    assert path.read_bytes() == b"again"
    assert sorted(p.name for p in path.parent.iterdir()) == ["b.json"]
    with pytest.raises(TypeError):
        write_bytes_atomic(path, "not bytes")  # a failed write keeps the old file, and no temporary
    assert path.read_bytes() == b"again"
    assert sorted(p.name for p in path.parent.iterdir()) == ["b.json"]
