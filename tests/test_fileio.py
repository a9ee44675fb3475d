"""Bounded reads and atomic writes (spherevs.fileio)."""
import os
import pathlib

import pytest

from spherevs.fileio import FileError, read_bytes, read_text, write_atomic


def test_read_refuses_devices_folders_and_large_files(tmp_path):
    with pytest.raises(FileError, match="not a regular file"):
        read_bytes("/dev/zero")
    with pytest.raises(FileError, match="not a regular file"):
        read_bytes(tmp_path)
    big = tmp_path / "big.toml"
    big.write_bytes(b"a" * 101)
    with pytest.raises(FileError, match="larger than the limit of 100"):
        read_bytes(big, max_bytes=100)
    assert read_bytes(big, max_bytes=101) == b"a" * 101
    with pytest.raises(FileError, match="cannot read"):
        read_bytes(tmp_path / "missing.toml")


def test_read_text_refuses_non_utf8(tmp_path):
    p = tmp_path / "x.toml"
    p.write_bytes(b"a = 1\n\xff\xfe")
    with pytest.raises(FileError, match="not UTF-8"):
        read_text(p)


def test_write_atomic_keeps_the_old_file_on_failure(tmp_path):
    p = tmp_path / "out.json"
    write_atomic(p, "old")

    class Boom(Exception):
        pass

    from spherevs.fileio import atomic_path
    with pytest.raises(Boom):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise Boom
    assert p.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["out.json"]          # no temporary file left


def test_write_atomic_names_the_file_when_it_cannot_write(tmp_path):
    with pytest.raises(FileError, match="cannot write"):
        write_atomic("/dev/full/x.json", "data")
    with pytest.raises(FileError, match="not a regular file"):
        write_atomic("/dev/full", "data")
    assert not pathlib.Path("/dev/full").is_file()
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):          # root ignores the mode: use a path under a file instead
            (tmp_path / "afile").write_text("")
            target = tmp_path / "afile" / "x.json"
        else:
            target = ro / "x.json"
        with pytest.raises(FileError, match="cannot write"):
            write_atomic(target, "data")
    finally:
        ro.chmod(0o700)


def test_json_safe_gives_valid_json():
    import json
    import numpy as np
    from spherevs.fileio import json_safe
    x = {"a": float("nan"), "b": [1.0, float("inf"), np.float64(-np.inf)], "c": np.array([1.5, np.nan]),
         "d": (np.int64(3), "s", None)}
    assert json.loads(json.dumps(json_safe(x), allow_nan=False)) == {
        "a": None, "b": [1.0, None, None], "c": [1.5, None], "d": [3, "s", None]}


def test_written_files_get_the_usual_mode(tmp_path):
    p = tmp_path / "x.json"
    old = os.umask(0o022)
    try:
        write_atomic(p, "x")
    finally:
        os.umask(old)
    assert p.stat().st_mode & 0o777 == 0o644
