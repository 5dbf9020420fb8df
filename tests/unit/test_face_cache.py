"""The default face's cache: hit, miss, damaged file, unwritable folder, key."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from morph_gpu import face_cache
from morph_gpu.face_cache import cache_dir, cache_key, cached_glb


def _glb(payload: bytes = b"x" * 20) -> bytes:
    body = b"JSON" + payload
    return b"glTF" + (2).to_bytes(4, "little") + (12 + len(body)).to_bytes(4, "little") + body


class Builder:
    """Counts builds (the real build takes seconds; what the cache does with the bytes is the
    subject here)."""

    def __init__(self, data: bytes) -> None:
        self.data, self.calls = data, 0

    def __call__(self) -> bytes:
        self.calls += 1
        return self.data


def test_miss_writes_then_hit_reads(tmp_path: Path) -> None:
    """The first call builds and writes face-<key>.glb; the second reads it without building;
    an older face file is removed; no temporary file is left."""
    (tmp_path / "face-old.glb").write_bytes(_glb())
    build = Builder(_glb(b"y" * 40))
    assert cached_glb(build, tmp_path) == build.data
    assert cached_glb(build, tmp_path) == build.data
    assert build.calls == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"face-{cache_key()}.glb"]


def test_damaged_file_is_rebuilt(tmp_path: Path) -> None:
    """A truncated cache file (length field disagrees) is rebuilt and replaced."""
    build = Builder(_glb())
    (tmp_path / f"face-{cache_key()}.glb").write_bytes(build.data[:-3])
    assert cached_glb(build, tmp_path) == build.data
    assert build.calls == 1
    assert (tmp_path / f"face-{cache_key()}.glb").read_bytes() == build.data


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_unwritable_folder_still_gives_the_face(tmp_path: Path) -> None:
    """A folder that cannot be written: the face is built and returned all the same."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        assert cached_glb(Builder(_glb()), folder) == _glb()
    finally:
        folder.chmod(0o700)


def test_cache_under_a_file_still_gives_the_face(tmp_path: Path) -> None:
    """A cache path that cannot be a folder (a file is in the way) falls back to the build."""
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder")
    build = Builder(_glb())
    assert cached_glb(build, blocker / "emomorph") == build.data
    assert cached_glb(build, blocker / "emomorph") == build.data
    assert build.calls == 2


def test_cache_dir_follows_xdg_and_can_be_off(monkeypatch: pytest.MonkeyPatch) -> None:
    """XDG_CACHE_HOME when absolute, else ~/.cache; EMOMORPH_FACE_CACHE=0 turns it off."""
    monkeypatch.setenv("XDG_CACHE_HOME", "/somewhere/cache")
    assert cache_dir() == Path("/somewhere/cache/emomorph")
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")
    assert cache_dir() == Path.home() / ".cache" / "emomorph"
    monkeypatch.setenv("EMOMORPH_FACE_CACHE", "0")
    assert cache_dir() is None


def test_key_covers_the_generator_source(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Another face.py gives another key (a stale face is never served)."""
    before = cache_key()
    for name in ("face.py", "model.py", "gltf.py"):
        (tmp_path / name).write_bytes((Path(face_cache.__file__).parent / name).read_bytes())
    (tmp_path / "face_cache.py").write_text("")
    monkeypatch.setattr(face_cache, "__file__", str(tmp_path / "face_cache.py"))
    assert cache_key() == before
    (tmp_path / "face.py").write_bytes((tmp_path / "face.py").read_bytes() + b"\n# edit\n")
    assert cache_key() != before
