"""rrbench.files: no write through a symbolic link, and keyed digests under the user's key."""

from __future__ import annotations

import os
import stat

import pytest

from rrbench import files
from rrbench.files import LinkedEntryError


@pytest.fixture
def key(tmp_path, monkeypatch):
    """A fresh per-user key file for one test."""
    path = tmp_path / "state" / "key"
    monkeypatch.setenv(files.KEY_ENV, str(path))
    monkeypatch.setattr(files, "_SECRETS", {})
    return path


@pytest.mark.parametrize("dangling", [False, True])
def test_atomic_write_refuses_a_link_and_leaves_its_target_alone(tmp_path, dangling):
    target = tmp_path / "outside.txt"
    if not dangling:
        target.write_text("the user's file")
    link = tmp_path / "run" / "config.toml"
    link.parent.mkdir()
    link.symlink_to(target)
    with pytest.raises(LinkedEntryError, match="config.toml: is a symbolic link"):
        files.atomic_write(link, "overwritten")
    assert (not target.exists()) if dangling else target.read_text() == "the user's file"
    assert sorted(p.name for p in link.parent.iterdir()) == ["config.toml"]  # no temporary


def test_atomic_write_replaces_a_file_whole_with_the_mode_of_a_new_file(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    os.chmod(path, 0o600)
    files.atomic_write(path, lambda handle: handle.write(b"new"))
    assert path.read_bytes() == b"new"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_a_temporary_file_is_never_an_existing_one(tmp_path):
    (tmp_path / "x.tmp").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(FileExistsError):
        files.open_new(tmp_path / "x.tmp")
    assert not (tmp_path / "elsewhere").exists()


def test_lock_and_directories_refuse_links(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "lock").symlink_to(tmp_path / "victim")
    with pytest.raises(LinkedEntryError, match="lock"):
        files.open_lock(tmp_path / "lock")
    assert not (tmp_path / "victim").exists()
    (tmp_path / "references").symlink_to(tmp_path / "real")
    with pytest.raises(LinkedEntryError, match="references"):
        files.real_directory(tmp_path / "references")
    with pytest.raises(OSError):
        files.read_no_link(tmp_path / "lock")
    handle = files.open_lock(tmp_path / "own-lock")
    handle.write("1\n")
    handle.close()
    assert (tmp_path / "own-lock").read_text() == "1\n"


def test_the_key_is_made_once_private_and_signs(key):
    first = files.keyed_digest("purpose", "a", b"b")
    assert first is not None and len(first) == 64
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert files.verify_digest(first, "purpose", "a", b"b")
    assert not files.verify_digest(first, "purpose", "ab", b"")  # parts are delimited
    assert not files.verify_digest(first, "other", "a", b"b")
    assert not files.verify_digest(None, "purpose", "a", b"b")
    files._SECRETS.clear()
    assert files.keyed_digest("purpose", "a", b"b") == first  # read back, not remade


def test_another_key_gives_other_digests(key, tmp_path, monkeypatch):
    first = files.keyed_digest("purpose", "x")
    monkeypatch.setenv(files.KEY_ENV, str(tmp_path / "other-key"))
    assert files.keyed_digest("purpose", "x") not in (None, first)


def test_without_a_readable_key_nothing_signs_or_verifies(tmp_path, monkeypatch):
    monkeypatch.setattr(files, "_SECRETS", {})
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(files.KEY_ENV, str(blocker / "key"))  # under a file: cannot be made
    assert files.secret() is None
    assert files.keyed_digest("purpose", "x") is None
    assert not files.verify_digest("0" * 64, "purpose", "x")
