"""Team directories: the files `wmds team` makes, their modes, and the refusals that keep a team.

Every test works in tmp_path, with umask 022 so that the modes checked are the code's doing.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from wmds.security import generate_key_file, load_key
from wmds.security.authority import AuthorityError, Credential, TeamAuthority
from wmds.security.team_dir import (
    TeamFileError,
    add_member,
    check_member_name,
    credential_path,
    find_member,
    init_team,
    list_members,
    load_authority,
    load_credential,
    load_revocation,
    next_serial,
    private_file_warning,
    revocation_path,
    revoke_member,
)

NOW = 1_700_000_000_000


@pytest.fixture(autouse=True)
def _umask() -> Iterator[None]:
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def mode(path: Path) -> int:
    return path.stat().st_mode & 0o777


def team(tmp_path: Path) -> Path:
    directory = tmp_path / "team"
    init_team(directory)
    add_member(directory, "mapper", "robot", "mapper-a1b2c3", issued_ms=NOW)
    add_member(directory, "op", "operator", "op-d4e5f6", robot="mapper-a1b2c3", issued_ms=NOW + 1)
    return directory


def test_init_makes_the_files_private(tmp_path: Path) -> None:
    directory = tmp_path / "a" / "team"
    made = init_team(directory)
    assert made.directory == directory and not made.team_key_kept and made.removed == ()
    assert sorted(p.name for p in directory.iterdir()) == ["authority.key", "members", "team.key"]
    assert mode(directory / "authority.key") == 0o600
    assert mode(directory / "team.key") == 0o600
    assert mode(directory / "members") == 0o700
    assert mode(directory) == 0o700 and mode(tmp_path / "a") == 0o700
    assert load_key(directory / "team.key") == made.team_key
    assert (directory / "team.key").read_text() == made.team_key.hex() + "\n"  # as keygen
    assert load_authority(directory).public_key == made.authority.public_key
    assert list_members(directory) == []


def test_init_refuses_an_existing_team_unless_forced(tmp_path: Path) -> None:
    directory = team(tmp_path)
    before = load_authority(directory).team_id
    key = load_key(directory / "team.key")
    with pytest.raises(TeamFileError) as exc:
        init_team(directory)
    message = str(exc.value)
    assert "\n" not in message and "already holds a team" in message
    assert f"team {before}" in message and "2 member credentials" in message
    assert "the team key team.key" in message and "--force" in message
    assert load_authority(directory).team_id == before and len(list_members(directory)) == 2

    made = init_team(directory, force=True)
    assert made.authority.team_id != before and load_authority(directory).team_id != before
    assert made.team_key != key and load_key(directory / "team.key") == made.team_key
    assert sorted(p.name for p in made.removed) == ["mapper.cred", "op.cred"]
    assert list_members(directory) == []
    assert mode(directory / "authority.key") == 0o600


def test_member_files_without_an_authority_are_a_team_too(tmp_path: Path) -> None:
    directory = team(tmp_path)
    (directory / "authority.key").unlink()
    with pytest.raises(TeamFileError, match="2 member credentials"):
        init_team(directory)
    assert not (directory / "authority.key").exists()


def test_init_keeps_a_team_key_of_today(tmp_path: Path) -> None:
    directory = tmp_path / "demo"
    key = generate_key_file(directory / "team.key")
    made = init_team(directory)
    assert made.team_key_kept and made.team_key == key
    assert load_key(directory / "team.key") == key


def test_init_refuses_a_broken_team_key_before_writing_anything(tmp_path: Path) -> None:
    directory = tmp_path / "demo"
    directory.mkdir()
    (directory / "team.key").write_text("not a key\n")
    with pytest.raises(TeamFileError, match="not a team key"):
        init_team(directory)
    assert not (directory / "authority.key").exists()
    assert init_team(directory, force=True).team_key == load_key(directory / "team.key")


def test_init_refuses_a_file(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(TeamFileError, match="not a directory"):
        init_team(tmp_path / "file")


def test_add_issues_a_private_credential(tmp_path: Path) -> None:
    directory = team(tmp_path)
    path = credential_path(directory, "op")
    assert path == directory / "members" / "op.cred" and mode(path) == 0o600
    credential = load_credential(path)
    assert (credential.member, credential.name, credential.role, credential.robot) == (
        "op-d4e5f6",
        "op",
        "operator",
        "mapper-a1b2c3",
    )
    authority = load_authority(directory)
    assert credential.authority_public_key == authority.public_key
    assert credential.certificate.verify(authority.public_key)
    assert credential.certificate.issued_ms == NOW + 1
    serials = [entry.certificate.serial for entry in list_members(directory) if entry.certificate]
    assert sorted(serials) == [1, 2]
    assert sorted(p.name for p in (directory / "members").iterdir()) == ["mapper.cred", "op.cred"]
    assert private_file_warning(path) is None


def test_add_refusals(tmp_path: Path) -> None:
    directory = team(tmp_path)
    with pytest.raises(TeamFileError, match="member 'op' already exists"):
        add_member(directory, "op", "analyst", "op-000000", issued_ms=NOW)
    with pytest.raises(TeamFileError, match="already 'mapper''s"):
        add_member(directory, "other", "analyst", "mapper-a1b2c3", issued_ms=NOW)
    with pytest.raises(TeamFileError, match="robot 'nobody-000000' is not a member"):
        add_member(directory, "op2", "operator", "op2-1", robot="nobody-000000", issued_ms=NOW)
    with pytest.raises(TeamFileError, match="holds no team") as exc:
        add_member(tmp_path / "none", "x", "robot", "x-1", issued_ms=NOW)
    assert "wmds team init" in str(exc.value)
    with pytest.raises(AuthorityError, match="lower-case word"):
        add_member(directory, "x", "Robot", "x-1", issued_ms=NOW)
    with pytest.raises(TeamFileError, match="may hold only"):
        add_member(directory, "../x", "robot", "x-1", issued_ms=NOW)
    assert sorted(p.name for p in (directory / "members").iterdir()) == ["mapper.cred", "op.cred"]


@pytest.mark.parametrize("name", ["", ".x", "-x", "a/b", "a.cred", "a b", "x" * 65, "é"])
def test_bad_member_names(name: str) -> None:
    with pytest.raises(TeamFileError, match="may hold only"):
        check_member_name(name)


def test_list_shows_bad_files_without_failing(tmp_path: Path) -> None:
    directory = team(tmp_path)
    members = directory / "members"
    (members / "junk.cred").write_text("{}")
    stranger = tmp_path / "stranger"
    init_team(stranger)
    add_member(stranger, "spy", "analyst", "spy-000001", issued_ms=NOW)
    (members / "spy.cred").write_bytes((stranger / "members" / "spy.cred").read_bytes())
    (members / "notes.txt").write_text("ignored")
    entries = {entry.name: entry for entry in list_members(directory)}
    assert sorted(entries) == ["junk", "mapper", "op", "spy"]
    assert entries["junk"].credential is None and "not a WMDS credential" in entries["junk"].error
    assert entries["spy"].credential is None and "another team" in entries["spy"].error
    assert entries["op"].error == "" and entries["op"].role == "operator"
    with pytest.raises(TeamFileError, match="member 'spy'"):
        find_member(directory, "spy")
    with pytest.raises(TeamFileError, match="'nobody' is not a member"):
        find_member(directory, "nobody")
    assert find_member(directory, "mapper").member == "mapper-a1b2c3"


def test_revoke_writes_a_signed_revocation(tmp_path: Path) -> None:
    directory = team(tmp_path)
    revocation = revoke_member(directory, "op", issued_ms=NOW + 5)
    path = revocation_path(directory, "op")
    assert mode(path) == 0o600 and load_revocation(path) == revocation
    assert dict(revocation.cut) == {"op-d4e5f6": 0} and revocation.member == "op-d4e5f6"
    assert revocation.verify(load_authority(directory).public_key)
    assert revocation.serial == 3 and revocation.issued_ms == NOW + 5
    entries = {entry.name: entry for entry in list_members(directory)}
    assert entries["op"].revoked and entries["op"].revocation == revocation
    assert not entries["mapper"].revoked
    assert next_serial(list(entries.values())) == 4

    with pytest.raises(TeamFileError, match="already revoked"):
        revoke_member(directory, "op", {"op-d4e5f6": 9}, issued_ms=NOW)
    assert load_revocation(path) == revocation
    again = revoke_member(
        directory, "op", {"op-d4e5f6": 9, "op-d4e5f6.1": 2}, issued_ms=NOW, force=True
    )
    assert load_revocation(path) == again and again.serial == 4
    assert again.allows("op-d4e5f6", 9) and not again.allows("op-d4e5f6.1", 3)


def test_revoke_refusals(tmp_path: Path) -> None:
    directory = team(tmp_path)
    with pytest.raises(AuthorityError, match="not an origin of member 'op-d4e5f6'"):
        revoke_member(directory, "op", {"mapper-a1b2c3": 1}, issued_ms=NOW)
    with pytest.raises(TeamFileError, match="'ghost' is not a member"):
        revoke_member(directory, "ghost", issued_ms=NOW)
    assert not revocation_path(directory, "op").exists()


def test_a_forged_revocation_file_is_listed_as_invalid(tmp_path: Path) -> None:
    directory = team(tmp_path)
    stranger = TeamAuthority.generate()
    forged = stranger.revoke("op-d4e5f6", {"op-d4e5f6": 0}, serial=1, issued_ms=NOW)
    revocation_path(directory, "op").write_bytes(forged.to_bytes())
    (entry,) = [e for e in list_members(directory) if e.name == "op"]
    assert not entry.revoked and "not signed by this team's authority" in entry.error
    revocation_path(directory, "mapper").write_bytes(b"\x00garbage")
    (entry,) = [e for e in list_members(directory) if e.name == "mapper"]
    assert not entry.revoked and "revocation" in entry.error


def test_file_errors_are_one_line(tmp_path: Path) -> None:
    directory = team(tmp_path)
    for path, fragment in (
        (tmp_path / "missing.cred", "does not exist"),
        (directory / "members", "is a directory"),
        (directory / "authority.key", "not a WMDS credential file"),
    ):
        with pytest.raises(TeamFileError) as exc:
            load_credential(path)
        assert fragment in str(exc.value) and "\n" not in str(exc.value)
        assert str(path) in str(exc.value)
    (tmp_path / "big.cred").write_bytes(b" " * 20000)
    with pytest.raises(TeamFileError, match="too large"):
        load_credential(tmp_path / "big.cred")
    (directory / "authority.key").write_text(json.dumps({"format": "wmds-credential"}))
    with pytest.raises(TeamFileError, match=r"authority\.key: not a WMDS authority key file"):
        load_authority(directory)


def test_private_file_warning(tmp_path: Path) -> None:
    directory = team(tmp_path)
    path = credential_path(directory, "op")
    path.chmod(0o644)
    warning = private_file_warning(path)
    assert warning is not None and "chmod 600" in warning and "0644" in warning
    assert isinstance(load_credential(path), Credential)  # still usable
