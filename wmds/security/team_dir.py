"""A team directory: the files of a team authority, as `wmds team` makes and reads them.

```
DIR/authority.key            the authority's private key (JSON, 0600): whoever sets up the team
DIR/team.key                 the datagram key, as `wmds keygen` makes it (0600): every member
DIR/members/                 0700
DIR/members/NAME.cred        a member's credential (JSON, 0600): that member only
DIR/members/NAME.revoked     the authority's signed revocation of NAME (msgpack, 0600)
```

Policy-free: which roles exist, and which member an operator may name as its robot, are the
caller's (`wmds.team_cli` reads them from the ontology). Time comes from the caller too
(`issued_ms`). Files are written whole or not at all (`wmds.security.keys`), never over an
existing one unless asked. Every failure is a `TeamFileError` with a one-line message.
"""

from __future__ import annotations

import os
import re
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from wmds.security.authority import (
    NAME_MAX,
    REVOCATION_MAX_BYTES,
    AuthorityError,
    Certificate,
    Credential,
    Revocation,
    TeamAuthority,
    public_key_of,
)
from wmds.security.keys import (
    KEY_FILE_NAME,
    KeyFileError,
    _make_dirs,
    _write_key,
    generate_key_file,
    load_key,
)

AUTHORITY_FILE = "authority.key"
TEAM_KEY_FILE = KEY_FILE_NAME  # "team.key"
MEMBERS_DIR = "members"
CREDENTIAL_SUFFIX = ".cred"
REVOCATION_SUFFIX = ".revoked"
_READ_MAX = max(REVOCATION_MAX_BYTES, 16384)
_MEMBER_NAME_RE = re.compile(f"[A-Za-z0-9][A-Za-z0-9_-]{{0,{NAME_MAX - 1}}}")


class TeamFileError(AuthorityError):
    """A team directory, or one of its files, is missing, unreadable or invalid."""


@dataclass(frozen=True)
class TeamInit:
    """What `init_team` made: the authority, the team key, and what it kept or removed."""

    directory: Path
    authority: TeamAuthority
    team_key: bytes
    team_key_kept: bool  # an existing DIR/team.key was kept (a team of today gets an authority)
    removed: tuple[Path, ...]  # the old team's member files, removed by `force`


@dataclass(frozen=True)
class MemberEntry:
    """One member of a team directory: its credential, its revocation if any, or what is
    wrong with its files (`error`; then `credential` may be None)."""

    name: str
    credential_path: Path
    credential: Credential | None
    revocation: Revocation | None
    error: str = ""

    @property
    def certificate(self) -> Certificate | None:
        return None if self.credential is None else self.credential.certificate

    @property
    def member(self) -> str:
        return "" if self.credential is None else self.credential.member

    @property
    def role(self) -> str:
        return "" if self.credential is None else self.credential.role

    @property
    def robot(self) -> str:
        return "" if self.credential is None else self.credential.robot

    @property
    def revoked(self) -> bool:
        return self.revocation is not None


def check_member_name(name: str) -> str:
    """A member's NAME, also its file name: 1 to 64 letters, digits, '_' or '-', starting
    with a letter or digit."""
    if not _MEMBER_NAME_RE.fullmatch(name):
        raise TeamFileError(
            f"member name {name[:70]!r} may hold only letters, digits, '_' and '-' (at most"
            f" {NAME_MAX}), starting with a letter or digit"
        )
    return name


def authority_path(directory: str | os.PathLike[str]) -> Path:
    return Path(directory).expanduser() / AUTHORITY_FILE


def team_key_path(directory: str | os.PathLike[str]) -> Path:
    return Path(directory).expanduser() / TEAM_KEY_FILE


def credential_path(directory: str | os.PathLike[str], name: str) -> Path:
    return Path(directory).expanduser() / MEMBERS_DIR / (check_member_name(name) + ".cred")


def revocation_path(directory: str | os.PathLike[str], name: str) -> Path:
    return Path(directory).expanduser() / MEMBERS_DIR / (check_member_name(name) + ".revoked")


# -- the team ----------------------------------------------------------------------------------


def init_team(directory: str | os.PathLike[str], *, force: bool = False) -> TeamInit:
    """Make a team in `directory`: a new authority key, the team key, the members directory.

    An existing team (an authority key, or member files) is kept, and `TeamFileError`
    raised saying what a new one would destroy, unless `force`: then the authority key and
    the team key are replaced and the old team's member files removed. A team key alone
    (a team of today, without an authority) is kept, so its nodes go on hearing each other.
    """
    directory = Path(directory).expanduser()
    if directory.exists() and not directory.is_dir():
        raise TeamFileError(f"{directory} is not a directory")
    auth_path = directory / AUTHORITY_FILE
    key_path = directory / TEAM_KEY_FILE
    old_files = _member_files(directory)
    if (auth_path.exists() or old_files) and not force:
        raise TeamFileError(_existing_team(directory, old_files))
    kept = key_path.exists() and not force
    try:
        team_key = load_key(key_path) if kept else b""  # checked before anything is written
    except KeyFileError as exc:
        raise TeamFileError(f"{exc} (delete it, or --force replaces it)") from None
    authority = TeamAuthority.generate()
    try:
        _make_dirs(directory)
        _write_key(auth_path, authority.to_bytes(), force)
    except FileExistsError:
        raise TeamFileError(f"{auth_path} already exists; not overwriting a team") from None
    except OSError as exc:
        raise TeamFileError(f"cannot write {auth_path}: {exc.strerror or exc}") from None
    if not kept:
        try:
            team_key = generate_key_file(key_path, force=force)
        except KeyFileError as exc:
            raise TeamFileError(str(exc)) from None
    _members_dir(directory)
    removed = []
    for path in old_files:
        try:
            path.unlink()
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise TeamFileError(f"cannot remove {path}: {exc.strerror or exc}") from None
        removed.append(path)
    return TeamInit(directory, authority, team_key, kept, tuple(removed))


def load_authority(directory: str | os.PathLike[str]) -> TeamAuthority:
    """The authority of the team in `directory`."""
    path = authority_path(directory)
    if not path.exists() and not path.is_symlink():
        raise TeamFileError(
            f"{Path(directory).expanduser()} holds no team: {path} does not exist (make the"
            f" team with `wmds team init {Path(directory).expanduser()}`)"
        )
    try:
        return TeamAuthority.from_bytes(_read(path, "authority key"))
    except TeamFileError:
        raise
    except AuthorityError as exc:
        raise TeamFileError(f"{path}: {exc}") from None


# -- members -----------------------------------------------------------------------------------


def add_member(
    directory: str | os.PathLike[str],
    name: str,
    role: str,
    member: str,
    *,
    robot: str = "",
    issued_ms: int,
    private_key: Ed25519PrivateKey | None = None,
) -> Credential:
    """Issue the credential of a new member `name` with id `member` (a fresh key pair unless
    `private_key` is given), write it to ``DIR/members/NAME.cred`` (0600) and return it.

    `robot` is a member id of this team (an operator's robot) or "". Refused: a `name` or
    `member` id the team already has, a `robot` it does not have.
    """
    directory = Path(directory).expanduser()
    authority = load_authority(directory)
    path = credential_path(directory, name)
    if path.exists() or path.is_symlink():
        raise TeamFileError(
            f"member {name!r} already exists ({path}); revoke it with `wmds team revoke`,"
            " or give the new member another name"
        )
    entries = list_members(directory, authority)
    ids = {entry.member: entry for entry in entries if entry.credential is not None}
    if member in ids:
        raise TeamFileError(f"member id {member!r} is already {ids[member].name!r}'s")
    if robot and robot not in ids:
        raise TeamFileError(f"robot {robot!r} is not a member of this team")
    key = Ed25519PrivateKey.generate() if private_key is None else private_key
    certificate = authority.issue(
        member,
        name,
        role,
        public_key_of(key),
        robot=robot,
        serial=next_serial(entries),
        issued_ms=issued_ms,
    )
    credential = Credential(key, certificate, authority.public_key)
    _members_dir(directory)
    try:
        _write_key(path, credential.to_bytes(), False)
    except FileExistsError:
        raise TeamFileError(f"member {name!r} already exists ({path})") from None
    except OSError as exc:
        raise TeamFileError(f"cannot write {path}: {exc.strerror or exc}") from None
    return credential


def list_members(
    directory: str | os.PathLike[str], authority: TeamAuthority | None = None
) -> list[MemberEntry]:
    """Every member of the team in `directory`, by name; a file that does not load or is not
    this team's gives an entry with its `error` (the others are still listed)."""
    directory = Path(directory).expanduser()
    authority = load_authority(directory) if authority is None else authority
    members = directory / MEMBERS_DIR
    try:
        names = sorted(p.name for p in members.iterdir())
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise TeamFileError(f"cannot list {members}: {exc.strerror or exc}") from None
    stems = sorted(
        {
            file[: -len(suffix)]
            for file in names
            for suffix in (CREDENTIAL_SUFFIX, REVOCATION_SUFFIX)
            if file.endswith(suffix) and _MEMBER_NAME_RE.fullmatch(file[: -len(suffix)])
        }
    )
    return [_entry(members, stem, authority) for stem in stems]


def find_member(
    directory: str | os.PathLike[str], name: str, authority: TeamAuthority | None = None
) -> MemberEntry:
    """The member `name` of the team in `directory`, with a valid credential."""
    check_member_name(name)
    for entry in list_members(directory, authority):
        if entry.name == name:
            if entry.credential is None:
                raise TeamFileError(f"member {name!r}: {entry.error}")
            return entry
    raise TeamFileError(
        f"{name!r} is not a member of the team in {Path(directory).expanduser()}"
        " (`wmds team list` shows them)"
    )


def next_serial(entries: list[MemberEntry]) -> int:
    """One more than the highest serial of the certificates and revocations in `entries`."""
    serials = [0]
    for entry in entries:
        if entry.credential is not None:
            serials.append(entry.credential.certificate.serial)
        if entry.revocation is not None:
            serials.append(entry.revocation.serial)
    return max(serials) + 1


def revoke_member(
    directory: str | os.PathLike[str],
    name: str,
    cut: Mapping[str, int] | None = None,
    *,
    issued_ms: int,
    force: bool = False,
) -> Revocation:
    """Revoke member `name`: write the authority's signed revocation with `cut` (origin ->
    last valid counter; None: nothing valid, ``{member id: 0}``) to
    ``DIR/members/NAME.revoked``. An existing revocation is replaced only with `force`."""
    directory = Path(directory).expanduser()
    authority = load_authority(directory)
    entries = list_members(directory, authority)
    entry = find_member(directory, name, authority)
    path = revocation_path(directory, name)
    if (path.exists() or path.is_symlink()) and not force:
        raise TeamFileError(
            f"member {name!r} is already revoked ({path}); --force replaces that file (a"
            " revocation already published to the team stays in force)"
        )
    revocation = authority.revoke(
        entry.member,
        {entry.member: 0} if cut is None else cut,
        serial=next_serial(entries),
        issued_ms=issued_ms,
    )
    try:
        _write_key(path, revocation.to_bytes(), force)
    except FileExistsError:
        raise TeamFileError(f"member {name!r} is already revoked ({path})") from None
    except OSError as exc:
        raise TeamFileError(f"cannot write {path}: {exc.strerror or exc}") from None
    return revocation


# -- files -------------------------------------------------------------------------------------


def load_credential(path: str | os.PathLike[str]) -> Credential:
    """The credential in file `path` (``wmds team add`` wrote it), checked."""
    path = Path(path).expanduser()
    try:
        return Credential.from_bytes(_read(path, "credential"))
    except TeamFileError:
        raise
    except AuthorityError as exc:
        raise TeamFileError(f"{path}: {exc}") from None


def load_revocation(path: str | os.PathLike[str]) -> Revocation:
    """The revocation in file `path` (``wmds team revoke`` wrote it); its signature is not
    checked here (`Revocation.verify`)."""
    path = Path(path).expanduser()
    try:
        return Revocation.from_bytes(_read(path, "revocation"))
    except TeamFileError:
        raise
    except AuthorityError as exc:
        raise TeamFileError(f"{path}: {exc}") from None


def private_file_warning(path: str | os.PathLike[str]) -> str | None:
    """A warning when users other than the owner may use file `path` (None when fine)."""
    path = Path(path).expanduser()
    try:
        mode = path.stat().st_mode
    except OSError:
        return None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (
            f"{path} can be read by other users (mode {stat.S_IMODE(mode):04o});"
            f" run `chmod 600 {path}`"
        )
    return None


def _read(path: Path, what: str) -> bytes:
    try:
        with path.open("rb") as file:
            data = file.read(_READ_MAX + 1)
    except FileNotFoundError:
        raise TeamFileError(f"{what} file {path} does not exist") from None
    except IsADirectoryError:
        raise TeamFileError(f"{what} file {path} is a directory") from None
    except PermissionError:
        raise TeamFileError(f"{what} file {path} is not readable by this user") from None
    except OSError as exc:
        raise TeamFileError(f"cannot read {what} file {path}: {exc.strerror or exc}") from None
    if len(data) > _READ_MAX:
        raise TeamFileError(f"{path} is too large to be a {what} file")
    return data


def _entry(members: Path, name: str, authority: TeamAuthority) -> MemberEntry:
    cred_path = members / (name + CREDENTIAL_SUFFIX)
    revoked_path = members / (name + REVOCATION_SUFFIX)
    credential: Credential | None = None
    revocation: Revocation | None = None
    errors: list[str] = []
    try:
        credential = load_credential(cred_path)
    except TeamFileError as exc:
        errors.append(str(exc))
    if credential is not None and credential.authority_public_key != authority.public_key:
        errors.append(f"{cred_path} was issued by another team ({credential.team})")
        credential = None
    if revoked_path.exists():
        try:
            revocation = load_revocation(revoked_path)
        except TeamFileError as exc:
            errors.append(str(exc))
        else:
            if not revocation.verify(authority.public_key):
                errors.append(f"{revoked_path} is not signed by this team's authority")
                revocation = None
            elif credential is not None and revocation.member != credential.member:
                errors.append(f"{revoked_path} revokes another member ({revocation.member})")
                revocation = None
    return MemberEntry(name, cred_path, credential, revocation, "; ".join(errors))


def _member_files(directory: Path) -> list[Path]:
    members = directory / MEMBERS_DIR
    try:
        return sorted(
            path
            for path in members.iterdir()
            if path.name.endswith((CREDENTIAL_SUFFIX, REVOCATION_SUFFIX))
        )
    except OSError:  # no members directory (yet), or not a directory
        return []


def _existing_team(directory: Path, member_files: list[Path]) -> str:
    what = []
    auth_path = directory / AUTHORITY_FILE
    if auth_path.exists():
        try:
            what.append(f"the authority key of team {load_authority(directory).team_id}")
        except TeamFileError:
            what.append(f"its authority key {AUTHORITY_FILE}")
    credentials = sum(path.name.endswith(CREDENTIAL_SUFFIX) for path in member_files)
    revocations = len(member_files) - credentials
    what.append(f"{credentials} member credential{'s' * (credentials != 1)}")
    if revocations:
        what.append(f"{revocations} revocation{'s' * (revocations != 1)}")
    if (directory / TEAM_KEY_FILE).exists():
        what.append(f"the team key {TEAM_KEY_FILE}")
    return (
        f"{directory} already holds a team; not overwriting it (--force would destroy"
        f" {', '.join(what)}: every member would need a new credential)"
    )


def _members_dir(directory: Path) -> None:
    members = directory / MEMBERS_DIR
    try:
        members.mkdir(mode=0o700, exist_ok=True)
        os.chmod(members, 0o700)  # mkdir's mode is masked by the umask; an old one is fixed
    except OSError as exc:
        raise TeamFileError(f"cannot make {members}: {exc.strerror or exc}") from None
