"""Team key files: generation, loading errors, permissions, default location and precedence.

Every test points the config directory and HOME at tmp_path: the real home is never touched.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from wmds.core.errors import WmdsError
from wmds.security import (
    INSECURE_WARNING,
    KeyFileError,
    default_key_path,
    generate_key_file,
    key_file_warning,
    key_id,
    load_key,
    resolve_team_key,
)


@pytest.fixture(autouse=True)
def _isolated_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("WMDS_CONFIG_DIR", str(tmp_path / "config"))
    monkeypatch.delenv("WMDS_TEAM_KEY_FILE", raising=False)
    monkeypatch.delenv("XDG_CONFIG_HOME", raising=False)


def mode(path: Path) -> int:
    return path.stat().st_mode & 0o777


def test_generate_then_load(tmp_path: Path) -> None:
    path = tmp_path / "a" / "b" / "team.key"
    old_umask = os.umask(0o022)
    try:
        key = generate_key_file(path)
    finally:
        os.umask(old_umask)
    assert len(key) == 32 and load_key(path) == key
    assert path.read_text() == key.hex() + "\n"
    assert mode(path) == 0o600
    assert mode(tmp_path / "a") == 0o700 and mode(tmp_path / "a" / "b") == 0o700
    assert key_file_warning(path) is None
    assert [p.name for p in path.parent.iterdir()] == ["team.key"]  # no temporary file left
    assert generate_key_file(tmp_path / "other.key") != key


def test_generate_refuses_to_overwrite_unless_forced(tmp_path: Path) -> None:
    path = tmp_path / "team.key"
    key = generate_key_file(path)
    with pytest.raises(KeyFileError, match="already exists"):
        generate_key_file(path)
    assert load_key(path) == key
    path.chmod(0o644)
    new = generate_key_file(path, force=True)
    assert new != key and load_key(path) == new and mode(path) == 0o600
    with pytest.raises(KeyFileError, match="directory"):
        generate_key_file(tmp_path, force=True)


def test_existing_directories_keep_their_mode(tmp_path: Path) -> None:
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o755)
    shared.chmod(0o755)
    generate_key_file(shared / "team.key")
    assert mode(shared) == 0o755


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "holds 0 hex characters"),
        (b"abcd\n", "holds 4 hex characters"),
        (b"00" * 31 + b"\n", "holds 62 hex characters"),
        (b"zz" * 32 + b"\n", "not hex"),
        (b"\xff" * 32, "not a team key"),
        (b"00" * 32 + b"\n", "all-zero"),
        (b"ab" * 5000, "too large"),
    ],
)
def test_load_errors_say_what_is_wrong(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "team.key"
    path.write_bytes(content)
    with pytest.raises(KeyFileError, match=message) as info:
        load_key(path)
    assert str(path) in str(info.value) and isinstance(info.value, WmdsError)


def test_load_accepts_upper_case_and_surrounding_whitespace(tmp_path: Path) -> None:
    path = tmp_path / "team.key"
    path.write_text("  " + "AB" * 32 + "\r\n\n")
    assert load_key(path) == b"\xab" * 32


def test_missing_unreadable_and_directory(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match=r"does not exist.*wmds keygen"):
        load_key(tmp_path / "nope.key")
    with pytest.raises(KeyFileError, match="is a directory"):
        load_key(tmp_path)
    if os.geteuid() != 0:  # root reads anything
        path = tmp_path / "locked.key"
        generate_key_file(path)
        path.chmod(0)
        with pytest.raises(KeyFileError, match="not readable"):
            load_key(path)


def test_readable_by_others_is_a_warning_not_a_failure(tmp_path: Path) -> None:
    path = tmp_path / "team.key"
    key = generate_key_file(path)
    path.chmod(0o644)
    assert load_key(path) == key
    warning = key_file_warning(path)
    assert warning is not None and "0644" in warning and "chmod 600" in warning
    resolved = resolve_team_key(str(path), False)
    assert resolved.key == key and resolved.warning == warning


def test_default_key_path() -> None:
    assert default_key_path({"WMDS_CONFIG_DIR": "/cfg", "HOME": "/h"}) == Path("/cfg/team.key")
    assert default_key_path({"XDG_CONFIG_HOME": "/x", "HOME": "/h"}) == Path("/x/wmds/team.key")
    assert default_key_path({"HOME": "/h"}) == Path("/h/.config/wmds/team.key")
    assert default_key_path({"WMDS_CONFIG_DIR": "", "XDG_CONFIG_HOME": "rel", "HOME": "/h"}) == (
        Path("/h/.config/wmds/team.key")
    )


def test_resolve_precedence(tmp_path: Path) -> None:
    explicit, from_env = tmp_path / "explicit.key", tmp_path / "env.key"
    k_explicit, k_env = generate_key_file(explicit), generate_key_file(from_env)
    env = {"WMDS_TEAM_KEY_FILE": str(from_env), "WMDS_CONFIG_DIR": str(tmp_path / "cfg")}

    resolved = resolve_team_key(str(explicit), False, env)
    assert (resolved.key, resolved.path, resolved.source) == (k_explicit, explicit, "--team-key")
    assert not resolved.created and not resolved.insecure
    assert str(explicit) in resolved.message and key_id(k_explicit).hex() in resolved.message

    resolved = resolve_team_key(None, False, env)
    assert (resolved.key, resolved.source) == (k_env, "WMDS_TEAM_KEY_FILE")
    assert resolved.fingerprint == key_id(k_env).hex()

    assert not (tmp_path / "cfg").exists()  # a named key never creates the default one
    created = resolve_team_key(None, False, {"WMDS_CONFIG_DIR": str(tmp_path / "cfg")})
    assert created.created and created.source == "default"
    assert created.path == tmp_path / "cfg" / "team.key"
    assert created.message.startswith(f"created team key {created.path}")
    assert "copy it to every teammate" in created.message
    assert mode(created.path) == 0o600 and mode(tmp_path / "cfg") == 0o700

    again = resolve_team_key(None, False, {"WMDS_CONFIG_DIR": str(tmp_path / "cfg")})
    assert again.key == created.key and not again.created  # the same key on later runs


def test_resolve_default_uses_home_when_nothing_is_set(tmp_path: Path) -> None:
    resolved = resolve_team_key(None, False, {"HOME": str(tmp_path / "h")})
    assert resolved.path == tmp_path / "h" / ".config" / "wmds" / "team.key" and resolved.created


def test_resolve_uses_os_environ_by_default(tmp_path: Path) -> None:
    resolved = resolve_team_key(None, False)
    assert resolved.path == tmp_path / "config" / "team.key" and resolved.created


def test_resolve_insecure() -> None:
    resolved = resolve_team_key(None, True, {"WMDS_TEAM_KEY_FILE": "/ignored"})
    assert resolved.insecure and resolved.key is None and resolved.path is None
    assert resolved.message == INSECURE_WARNING and resolved.message.startswith("INSECURE")
    assert resolved.fingerprint == ""
    with pytest.raises(KeyFileError, match="exclude each other"):
        resolve_team_key("some.key", True, {})


def test_named_missing_file_is_an_error_not_a_new_team(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match=r"does not exist.*named by --team-key"):
        resolve_team_key(str(tmp_path / "typo.key"), False, {})
    with pytest.raises(KeyFileError, match="named by WMDS_TEAM_KEY_FILE"):
        resolve_team_key(None, False, {"WMDS_TEAM_KEY_FILE": str(tmp_path / "typo.key")})
    assert not (tmp_path / "typo.key").exists()


def test_default_location_that_cannot_be_created(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(KeyFileError, match="cannot create"):
        resolve_team_key(None, False, {"WMDS_CONFIG_DIR": str(blocker / "cfg")})


def test_a_member_takes_its_team_directory_s_key_and_never_makes_one(tmp_path: Path) -> None:
    team = tmp_path / "team"
    (team / "members").mkdir(parents=True)
    credential = team / "members" / "op.cred"
    credential.write_text("{}")  # resolving the key does not read the credential
    env = {"WMDS_CONFIG_DIR": str(tmp_path / "cfg")}
    with pytest.raises(KeyFileError, match="no team key for the credential"):
        resolve_team_key(None, False, env, credential_file=credential)
    assert not (tmp_path / "cfg").exists()  # a member never starts a team of its own
    key = generate_key_file(team / "team.key")
    resolved = resolve_team_key(None, False, env, credential_file=credential)
    assert resolved.key == key and resolved.path == team / "team.key"
    assert "credential's team directory" in resolved.message
    other = tmp_path / "other.key"
    other_key = generate_key_file(other)  # --team-key still wins
    assert resolve_team_key(str(other), False, env, credential_file=credential).key == other_key
    loose = tmp_path / "op.cred"  # a credential outside a team directory: the default key
    default = resolve_team_key(None, False, env)  # created
    assert resolve_team_key(None, False, env, credential_file=loose).key == default.key
