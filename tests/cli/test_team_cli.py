"""`wmds team init|add|list|revoke`: as real processes end to end, and in-process for the
command-line errors. Every error is one line on stderr (exit 2 for a bad command line, 1 for a
failure) and never a traceback.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path
from typing import get_args

import pytest

from wmds.cli import main
from wmds.security import generate_key_file, key_id, load_key
from wmds.security.team_dir import find_member, load_authority, load_credential, load_revocation
from wmds.services.ontology import Role

TIMEOUT = 30.0


def wmds(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(
        [sys.executable, "-m", "wmds", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=TIMEOUT,
    )


def ok(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 0, (result.stdout, result.stderr)
    assert result.stderr == "", result.stderr
    return result.stdout


def one_line_error(result: subprocess.CompletedProcess[str], code: int, fragment: str) -> None:
    assert result.returncode == code, (result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("wmds team: error: ") and fragment in lines[0], lines[0]


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_a_team_end_to_end(tmp_path: Path) -> None:
    os.chmod(tmp_path, 0o755)
    out = ok(wmds("team", "init", "team", cwd=tmp_path))
    directory = tmp_path / "team"
    authority = load_authority(directory)
    team_key = load_key(directory / "team.key")
    assert f"made team {authority.team_id} in team" in out
    assert f"id {key_id(team_key).hex()}" in out and "copy it to every member" in out
    assert mode(directory / "authority.key") == 0o600 and mode(directory / "team.key") == 0o600
    assert mode(directory / "members") == 0o700

    out = ok(wmds("team", "add", "team", "mapper", "--role", "robot", cwd=tmp_path))
    assert "issued team/members/mapper.cred" in out and "--credential" in out
    out = ok(
        wmds("team", "add", "team", "op-1", "--role", "operator", "--robot", "mapper", cwd=tmp_path)
    )
    assert "commands mapper (mapper-" in out
    ok(wmds("team", "add", "team", "Boss", "--role", "commander", cwd=tmp_path))

    mapper = load_credential(directory / "members" / "mapper.cred")
    operator = load_credential(directory / "members" / "op-1.cred")
    boss = load_credential(directory / "members" / "Boss.cred")
    for credential, name, role in ((mapper, "mapper", "robot"), (operator, "op-1", "operator")):
        assert credential.name == name and credential.role == role
        assert credential.member.startswith(f"{name}-") and len(credential.member) == len(name) + 7
    assert boss.member.startswith("boss-")  # the slug of the name, as a node makes its id
    assert operator.robot == mapper.member and mapper.robot == "" and boss.robot == ""
    for credential in (mapper, operator, boss):
        assert credential.authority_public_key == authority.public_key
        assert credential.certificate.verify(authority.public_key)
    for name in ("mapper", "op-1", "Boss"):
        assert mode(directory / "members" / f"{name}.cred") == 0o600

    table = ok(wmds("team", "list", "team", cwd=tmp_path)).splitlines()
    assert table[0] == f"team {authority.team_id} in team: 3 members"
    assert table[1].split() == ["NAME", "MEMBER", "ID", "ROLE", "ROBOT", "STATUS"]
    rows = {line.split()[0]: line.split() for line in table[2:]}
    assert rows["op-1"] == ["op-1", operator.member, "operator", "mapper", "active"]
    assert rows["mapper"] == ["mapper", mapper.member, "robot", "active"]

    out = ok(wmds("team", "revoke", "team", "op-1", cwd=tmp_path))
    assert f"revoked op-1 ({operator.member})" in out and "none of its records" in out
    revocation = load_revocation(directory / "members" / "op-1.revoked")
    assert revocation.verify(authority.public_key) and dict(revocation.cut) == {operator.member: 0}
    out = ok(
        wmds(
            "team", "revoke", "team", "mapper",
            "--cut", f"{mapper.member}=120", "--cut", f"{mapper.member}.2=7", cwd=tmp_path,
        )
    )  # fmt: skip
    assert f"{mapper.member} up to 120" in out and f"{mapper.member}.2 up to 7" in out
    revocation = load_revocation(directory / "members" / "mapper.revoked")
    assert revocation.allows(mapper.member, 120) and not revocation.allows(mapper.member, 121)
    assert not revocation.allows(f"{mapper.member}.1", 1)

    listed = json.loads(ok(wmds("team", "list", "--json", "team", cwd=tmp_path)))
    assert listed["team"] == authority.team_id
    members = {row["name"]: row for row in listed["members"]}
    assert sorted(members) == ["Boss", "mapper", "op-1"]
    assert members["op-1"]["revoked"] and members["op-1"]["cut"] == {operator.member: 0}
    assert members["op-1"]["robot"] == mapper.member and members["op-1"]["robot_name"] == "mapper"
    assert members["mapper"]["cut"] == {mapper.member: 120, f"{mapper.member}.2": 7}
    assert not members["Boss"]["revoked"] and members["Boss"]["cut"] is None
    assert members["Boss"]["public_key"] == boss.public_key.hex()
    assert sorted(row["serial"] for row in listed["members"]) == [1, 2, 3]
    assert all(row["error"] == "" for row in listed["members"])
    table = ok(wmds("team", "list", "team", cwd=tmp_path))
    assert table.count("revoked") == 2 and table.count("active") == 1


def test_init_refuses_an_existing_team_and_force_replaces_it(tmp_path: Path) -> None:
    ok(wmds("team", "init", "t", cwd=tmp_path))
    ok(wmds("team", "add", "t", "a", "--role", "analyst", cwd=tmp_path))
    before = load_authority(tmp_path / "t").team_id
    one_line_error(wmds("team", "init", "t", cwd=tmp_path), 1, "already holds a team")
    assert load_authority(tmp_path / "t").team_id == before
    out = ok(wmds("team", "init", "--force", "t", cwd=tmp_path))
    assert "removed 1 member file of the old team" in out
    assert load_authority(tmp_path / "t").team_id != before
    assert not (tmp_path / "t" / "members" / "a.cred").exists()


def test_init_keeps_the_team_key_of_a_team_of_today(tmp_path: Path) -> None:
    key = generate_key_file(tmp_path / "demo" / "team.key")
    out = ok(wmds("team", "init", "demo", cwd=tmp_path))
    assert f"(kept, id {key_id(key).hex()}" in out
    assert load_key(tmp_path / "demo" / "team.key") == key


def test_a_failure_in_a_real_process_is_one_line(tmp_path: Path) -> None:
    one_line_error(
        wmds("team", "add", "none", "x", "--role", "robot", cwd=tmp_path), 1, "holds no team"
    )


def test_failures_exit_1_with_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)

    def fails(fragment: str, *argv: str) -> None:
        capsys.readouterr()
        assert main(["team", *argv]) == 1
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        assert err.startswith("wmds team: error: ") and fragment in err, err

    fails("wmds team init none", "list", "none")
    fails("holds no team", "revoke", "none", "x")
    assert main(["team", "init", "t"]) == 0
    assert main(["team", "add", "t", "cmd", "--role", "commander"]) == 0
    fails("already exists", "add", "t", "cmd", "--role", "analyst")
    fails("'nobody' is not a member", "add", "t", "op", "--role", "operator", "--robot", "nobody")
    fails(
        "'cmd' is a commander, not a robot", "add", "t", "op", "--role", "operator", "--robot=cmd"
    )
    fails("not a member", "revoke", "t", "ghost")
    fails("not an origin of member", "revoke", "t", "cmd", "--cut", "other-123456=5")
    assert main(["team", "revoke", "t", "cmd"]) == 0
    fails("already revoked", "revoke", "t", "cmd")
    assert main(["team", "revoke", "--force", "t", "cmd"]) == 0
    assert sorted(p.name for p in (tmp_path / "t" / "members").iterdir()) == [
        "cmd.cred",
        "cmd.revoked",
    ]
    (tmp_path / "t" / "members" / "cmd.cred").write_text("{}")
    fails("not a WMDS credential file", "revoke", "--force", "t", "cmd")


def test_list_warns_about_bad_files(tmp_path: Path) -> None:
    ok(wmds("team", "init", "t", cwd=tmp_path))
    (tmp_path / "t" / "members" / "broken.cred").write_text("{}")
    result = wmds("team", "list", "t", cwd=tmp_path)
    assert result.returncode == 0 and "Traceback" not in result.stderr
    assert result.stdout.splitlines()[-1].split() == ["broken", "invalid"]
    assert result.stderr.startswith("wmds team: warning: broken: ")


# -- in-process ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["team"], "required"),
        (["team", "frob"], "invalid choice"),
        (["team", "init"], "required: DIR"),
        (["team", "add", "t", "x"], "--role"),
        (["team", "add", "t", "x", "--role", "pilot"], "invalid choice: 'pilot'"),
        (["team", "add", "t", "x", "--role", "operator"], "give --robot R"),
        (["team", "add", "t", "x", "--role", "analyst", "--robot", "m"], "operator only"),
        (["team", "add", "t", "../x", "--role", "robot"], "may hold only"),
        (["team", "add", "t", "x", "--role", "operator", "--robot", "a/b"], "may hold only"),
        (["team", "revoke", "t", "x", "--cut", "nocounter"], "is not ORIGIN=COUNTER"),
        (["team", "revoke", "t", "x", "--cut", "x=-1"], "not a whole number"),
        (["team", "revoke", "t", "x", "--cut", "x=1e3"], "not a whole number"),
        (["team", "revoke", "t", "x", "--cut", "bad origin=1"], "node id"),
        (["team", "revoke", "t", "x", "--cut", "x=1", "--cut", "x=2"], "names origin 'x' twice"),
        (["team", "list"], "required"),
    ],
)
def test_bad_command_lines_exit_2_with_one_line(
    argv: list[str],
    fragment: str,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("wmds team: error: ") and fragment in err


def test_help_lists_the_ontology_roles(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["team", "--help"]) == 0
    out = capsys.readouterr().out
    for command in ("init", "add", "list", "revoke", "authority.key", "team.key"):
        assert command in out
    assert main(["team", "add", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    members = [role for role in get_args(Role) if role != "tak"]  # a gateway's TAK users
    assert ", ".join(members) in out and "--robot R" in out
    assert "gateway" in members
    assert main(["team", "revoke", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--cut ORIGIN=COUNTER" in out and "publishes it" in out
    assert main(["--help"]) == 0
    assert "team" in capsys.readouterr().out


def test_other_commands_do_not_import_the_ontology() -> None:
    code = (
        "import sys; from wmds.cli import build_parser; build_parser().parse_args(['keys',"
        " 'team']); print('wmds.services.ontology' in sys.modules)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_find_member_by_name_after_add(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["team", "init", "t"]) == 0
    assert main(["team", "add", "t", "surveyor", "--role", "sim"]) == 0
    assert main(["team", "add", "t", "op-2", "--role", "operator", "--robot", "surveyor"]) == 0
    assert find_member("t", "op-2").robot == find_member("t", "surveyor").member
    assert main(["team", "revoke", "t", "surveyor"]) == 0
    assert main(["team", "add", "t", "op-3", "--role", "operator", "--robot", "surveyor"]) == 1
