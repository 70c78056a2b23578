"""Team key files: making them, loading them, and choosing which one a node uses.

A team key is 32 random bytes stored as 64 hex characters and a newline in a file only its
owner may read (mode 0600). `resolve_team_key` implements the precedence a node follows:
``--team-key FILE``, else ``$WMDS_TEAM_KEY_FILE``, else the default location
(`default_key_path`), where the key is created on first use so it can be copied to teammates.
``--insecure`` uses no key at all. Every error is a `KeyFileError` that names the file and says
what to do.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from wmds.core.errors import WmdsError
from wmds.security.seal import INSECURE_WARNING, KEY_SIZE, key_id

KEY_FILE_NAME = "team.key"
ENV_KEY_FILE = "WMDS_TEAM_KEY_FILE"
ENV_CONFIG_DIR = "WMDS_CONFIG_DIR"
_MAX_FILE_BYTES = 4096


class KeyFileError(WmdsError):
    """A team key file is missing, unreadable or not a team key."""


@dataclass(frozen=True)
class ResolvedKey:
    """The key a node runs with, where it came from, and the line to tell the user."""

    key: bytes | None  # None when insecure
    path: Path | None
    created: bool  # the key file was made just now (first use of the default location)
    insecure: bool
    message: str  # one line for the user
    source: str = ""  # "--team-key", "WMDS_TEAM_KEY_FILE", "default" or "insecure"
    warning: str | None = None  # e.g. the file is readable by others

    @property
    def fingerprint(self) -> str:
        """The key's id in hex (shown in status: teammates with the same key see the same)."""
        return "" if self.key is None else key_id(self.key).hex()


def generate_key_file(path: str | os.PathLike[str], *, force: bool = False) -> bytes:
    """Write a new random team key to `path` (mode 0600) and return it.

    Missing parent directories are created with mode 0700. An existing file is kept, and
    `KeyFileError` raised, unless `force` is true: overwriting a team key locks the node out of
    its team.
    """
    path = Path(path).expanduser()
    if path.exists() and not force:
        raise KeyFileError(
            f"{path} already exists; not overwriting a team key (`wmds keygen --force {path}`"
            " replaces it, and then every teammate needs the new key)"
        )
    if path.is_dir():
        raise KeyFileError(f"{path} is a directory, not a key file")
    try:
        _make_dirs(path.parent)
    except OSError as exc:
        raise KeyFileError(f"cannot create directory {path.parent}: {exc.strerror}") from None
    key = secrets.token_bytes(KEY_SIZE)
    try:
        _write_key(path, (key.hex() + "\n").encode("ascii"), force)
    except FileExistsError:
        raise KeyFileError(f"{path} already exists; not overwriting a team key") from None
    except OSError as exc:
        raise KeyFileError(f"cannot write key file {path}: {exc.strerror or exc}") from None
    return key


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The team key stored in `path`; `KeyFileError` says what is wrong when it is not one."""
    path = Path(path).expanduser()
    try:
        with path.open("rb") as file:
            raw = file.read(_MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise KeyFileError(
            f"team key file {path} does not exist; make one with `wmds keygen {path}`"
            " or copy the team's key there"
        ) from None
    except IsADirectoryError:
        raise KeyFileError(f"team key file {path} is a directory") from None
    except PermissionError:
        raise KeyFileError(f"team key file {path} is not readable by this user") from None
    except OSError as exc:
        raise KeyFileError(f"cannot read team key file {path}: {exc.strerror}") from None
    expected = f"{2 * KEY_SIZE} hex characters (make one with `wmds keygen FILE`)"
    if len(raw) > _MAX_FILE_BYTES:
        raise KeyFileError(f"{path} is too large to be a team key: it should hold {expected}")
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise KeyFileError(f"{path} is not a team key: it should hold {expected}") from None
    if any(c not in "0123456789abcdefABCDEF" for c in text):
        raise KeyFileError(f"{path} is not a team key: it is not hex; it should hold {expected}")
    if len(text) != 2 * KEY_SIZE:
        raise KeyFileError(
            f"{path} holds {len(text)} hex characters, not a team key: it should hold {expected}"
        )
    key = bytes.fromhex(text)
    if key == bytes(KEY_SIZE):
        raise KeyFileError(f"{path} holds an all-zero key; make a real one with `wmds keygen`")
    return key


def key_file_warning(path: str | os.PathLike[str]) -> str | None:
    """A warning when others than the owner may read the key file (None when it is fine)."""
    path = Path(path).expanduser()
    try:
        mode = path.stat().st_mode
    except OSError:
        return None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (
            f"team key file {path} can be read by other users (mode {stat.S_IMODE(mode):04o});"
            f" run `chmod 600 {path}`"
        )
    return None


def default_key_path(env: Mapping[str, str] | None = None) -> Path:
    """``$WMDS_CONFIG_DIR/team.key``, else ``$XDG_CONFIG_HOME/wmds/team.key``, else
    ``~/.config/wmds/team.key`` (empty variables count as unset)."""
    env = os.environ if env is None else env
    config_dir = env.get(ENV_CONFIG_DIR)
    if config_dir:
        return Path(config_dir).expanduser() / KEY_FILE_NAME
    xdg = env.get("XDG_CONFIG_HOME")
    if xdg and Path(xdg).is_absolute():  # the XDG spec ignores relative paths
        return Path(xdg) / "wmds" / KEY_FILE_NAME
    home = env.get("HOME")
    base = Path(home) if home else Path.home()
    return base / ".config" / "wmds" / KEY_FILE_NAME


def resolve_team_key(
    team_key_file: str | os.PathLike[str] | None,
    insecure: bool,
    env: Mapping[str, str] | None = None,
    *,
    credential_file: str | os.PathLike[str] | None = None,
) -> ResolvedKey:
    """The key a node uses: `team_key_file` (``--team-key``), else ``$WMDS_TEAM_KEY_FILE``,
    else the default location, created on first use. `insecure` (``--insecure``) uses none.

    A named file (option or variable) must exist: a typo must not silently start a new team.
    A node with a member credential (`credential_file`, ``--credential``) belongs to a team
    that exists already: after the option and the variable it takes the team key of the
    team directory its credential is in (``DIR/team.key`` for ``DIR/members/NAME.cred``,
    as `wmds team` lays them out), then the default location if a key is there; it never
    creates one (a new key would make it a team of its own).
    """
    env = os.environ if env is None else env
    if insecure:
        if team_key_file is not None:
            raise KeyFileError("--team-key and --insecure exclude each other; choose one")
        return ResolvedKey(None, None, False, True, INSECURE_WARNING, "insecure")
    if team_key_file is not None:
        return _named(Path(team_key_file).expanduser(), "--team-key")
    from_env = env.get(ENV_KEY_FILE)
    if from_env:
        return _named(Path(from_env).expanduser(), ENV_KEY_FILE)
    path = default_key_path(env)
    if credential_file is not None:
        beside = team_key_beside(credential_file)
        if beside is not None:
            return _named(beside, "the credential's team directory")
        if path.exists():
            return _loaded(path, "default", created=False)
        raise KeyFileError(
            f"no team key for the credential {Path(credential_file).expanduser()}: give the"
            f" team's key with --team-key FILE (its team directory's {KEY_FILE_NAME}; none is"
            f" next to the credential, nor at {path})"
        )
    if path.exists():
        return _loaded(path, "default", created=False)
    try:
        key = generate_key_file(path)
    except KeyFileError:
        if not path.exists():  # not a race with another node creating it at the same time
            raise
        return _loaded(path, "default", created=False)
    return ResolvedKey(
        key,
        path,
        True,
        False,
        f"created team key {path} (id {key_id(key).hex()}): copy it to every teammate",
        "default",
    )


def team_key_beside(credential_file: str | os.PathLike[str]) -> Path | None:
    """``DIR/team.key`` when `credential_file` is ``DIR/members/NAME.cred`` and that key
    file exists (the layout of a team directory: `wmds.security.team_dir`), else None."""
    credential = Path(credential_file).expanduser()
    if credential.parent.name != "members":
        return None
    candidate = credential.parent.parent / KEY_FILE_NAME
    return candidate if candidate.exists() or candidate.is_symlink() else None


def _named(path: Path, source: str) -> ResolvedKey:
    try:
        return _loaded(path, source, created=False)
    except KeyFileError as exc:
        raise KeyFileError(f"{exc} (named by {source})") from None


def _loaded(path: Path, source: str, *, created: bool) -> ResolvedKey:
    key = load_key(path)
    message = f"using team key {path} (id {key_id(key).hex()}, from {source})"
    return ResolvedKey(key, path, created, False, message, source, key_file_warning(path))


def _write_key(path: Path, data: bytes, force: bool) -> None:
    """Put `data` at `path` whole or not at all: a reader never sees a half-written key."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        _write_file(tmp, data, os.O_EXCL)
        if force:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # fails if the file exists, even if made a moment ago
            except FileExistsError:
                raise
            except OSError:  # no hard links (a FAT USB stick): exclusive create instead
                _write_file(path, data, os.O_EXCL)
    finally:
        tmp.unlink(missing_ok=True)
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass  # durability of the directory entry is best effort here


def _write_file(path: Path, data: bytes, flags: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | flags, 0o600)
    try:
        with os.fdopen(fd, "wb") as file:
            os.fchmod(file.fileno(), 0o600)  # whatever the umask says
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
    except BaseException:
        path.unlink(missing_ok=True)
        raise


def _make_dirs(directory: Path) -> None:
    """Create `directory` and its missing parents with mode 0700 (existing ones are left)."""
    missing = []
    while not directory.exists():
        missing.append(directory)
        if directory.parent == directory:
            break
        directory = directory.parent
    for new in reversed(missing):
        try:
            new.mkdir(mode=0o700)
        except FileExistsError:
            continue
        os.chmod(new, 0o700)  # mkdir's mode is masked by the umask
