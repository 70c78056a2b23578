"""Who may use a node's REST API: its token, its ``node.json``, and how clients find both.

Every request but ``/openapi.json`` carries ``Authorization: Bearer TOKEN``. The token is 32
random bytes (base64url), made at the node's first start and kept in ``DATA_DIR/node.json``
(field ``token``; the file is written whole, mode 0600), so a node restarted on its data
directory keeps it and only the user who runs the node (and root) can read it.

Clients (`wmds put|get|...`, `RestStore`, ``wm-console --attach``) find their node with
`resolve_node`: ``--node URL|DIR|FILE``, else ``$WMDS_NODE``, else ``./node.json``, else
`DEFAULT_URL`. The token comes from ``$WMDS_TOKEN`` when it is set, else from the
``node.json`` the node was found by (a bare URL has none). When the node refuses the token,
`refusal_message` says which node was reached and how to give the right token.

On a loopback bind the server also refuses requests whose ``Host`` header is not a loopback
name or address (`host_is_loopback`): a web page whose DNS name was rebound to 127.0.0.1
cannot talk to the node, even though the browser would connect.

Kept free of FastAPI, uvicorn and httpx: the server and every client share it.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import json
import os
import re
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wmds.node_options import NODE_FILE

ENV_TOKEN = "WMDS_TOKEN"
ENV_NODE = "WMDS_NODE"
DEFAULT_URL = "http://127.0.0.1:47080"
TOKEN_FIELD = "token"
TOKEN_BYTES = 32
AUTHORIZATION = "Authorization"
SCHEME = "Bearer"

_TOKEN_RE = re.compile(r"[A-Za-z0-9_-]{16,256}")

NEEDS_TOKEN = (
    "this node needs its token: send the header 'Authorization: Bearer TOKEN', TOKEN being"
    " the 'token' field of node.json in the node's data directory"
)
BAD_SCHEME = (
    "the Authorization header must be 'Bearer TOKEN', TOKEN being the 'token' field of"
    " node.json in the node's data directory"
)
WRONG_TOKEN = (
    "wrong token: this node's token is the 'token' field of node.json in its data directory"
)


class NodeFileError(ValueError):
    """A node (its URL or its ``node.json``) that cannot be found or read (one line)."""


# -- the token ---------------------------------------------------------------------------------


def new_token() -> str:
    """A fresh random token: 32 bytes, base64url (43 characters)."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def valid_token(token: object) -> bool:
    """True for a token this module could have made (base64url, 16..256 characters)."""
    return isinstance(token, str) and _TOKEN_RE.fullmatch(token) is not None


def node_token(data_dir: Path) -> str:
    """The token kept in `data_dir`'s ``node.json``, or a new one if it holds none (the
    caller writes it there with `write_node_file`)."""
    try:
        info = read_node_file(Path(data_dir) / NODE_FILE)
    except NodeFileError:
        return new_token()
    token = info.get(TOKEN_FIELD)
    return token if valid_token(token) else new_token()


def check_authorization(header: bytes | None, token: bytes) -> str | None:
    """Why an ``Authorization`` header value does not carry `token` (None: it does).

    The token is compared in constant time (`hmac.compare_digest`)."""
    if header is None:
        return NEEDS_TOKEN
    scheme, _, given = header.strip().partition(b" ")
    if scheme.lower() != SCHEME.lower().encode() or not given.strip():
        return BAD_SCHEME
    if not hmac.compare_digest(given.strip(), token):
        return WRONG_TOKEN
    return None


def auth_headers(token: str | None) -> dict[str, str]:
    """The request headers that carry `token` (none without one)."""
    return {AUTHORIZATION: f"{SCHEME} {token}"} if token else {}


# -- node.json ---------------------------------------------------------------------------------


def read_node_file(path: Path) -> dict[str, Any]:
    """The JSON object of a ``node.json`` (`NodeFileError` if it cannot be read)."""
    try:
        info = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise NodeFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise NodeFileError(f"{path} is not valid JSON ({exc})") from None
    if not isinstance(info, dict):
        raise NodeFileError(f"{path} holds no JSON object (it should be written by `wmds run`)")
    return info


def write_node_file(path: Path, info: Mapping[str, Any]) -> None:
    """Write `info` as JSON to `path` whole or not at all, mode 0600 (it holds the token).

    A temporary file is created 0600 (never through a symlink), synced, and renamed over
    `path`; a reader sees the old file or the new one, never a part."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    data = (json.dumps(dict(info), indent=2) + "\n").encode("utf-8")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(tmp, flags, 0o600)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    with contextlib.suppress(OSError):
        directory = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(directory)
        finally:
            os.close(directory)


# -- finding a node ----------------------------------------------------------------------------


@dataclass(frozen=True)
class NodeTarget:
    """A node a client talks to: its REST `url`, the `token` to send (None: none known), where
    the token came from (`token_source`: ``$WMDS_TOKEN``, a node.json path, "the token
    given", or ""), and the node.json it was found by with the node it names (`expected`,
    ``"id (name)"``), for messages."""

    url: str
    token: str | None = None
    token_source: str = ""
    node_file: Path | None = None
    expected: str = ""


def resolve_node(
    choice: str | os.PathLike[str] | None,
    env: Mapping[str, str] | None = None,
    *,
    option: str = "--node",
) -> NodeTarget:
    """The node `choice` names (a URL, a data directory or a ``node.json``; None: ``$WMDS_NODE``,
    else ``./node.json``, else `DEFAULT_URL`), with its token (``$WMDS_TOKEN`` wins)."""
    env = os.environ if env is None else env
    env_token = (env.get(ENV_TOKEN) or "").strip() or None
    text = os.fspath(choice) if choice is not None else None
    text = text or env.get(ENV_NODE) or None
    if text is None:
        local = Path(NODE_FILE)
        if local.is_file():
            return _from_file(local, env_token)
        return NodeTarget(DEFAULT_URL, env_token, f"${ENV_TOKEN}" if env_token else "")
    if text.startswith(("http://", "https://")):
        return NodeTarget(text.strip().rstrip("/"), env_token, f"${ENV_TOKEN}" if env_token else "")
    path = Path(text).expanduser()
    if path.is_dir():
        path = path / NODE_FILE
    if path.is_file():
        return _from_file(path, env_token)
    raise NodeFileError(
        f"{option} {text!r} is neither a URL (http://HOST:PORT) nor a data directory or"
        f" {NODE_FILE} file of `wmds run`"
    )


def _from_file(path: Path, env_token: str | None) -> NodeTarget:
    info = read_node_file(path)
    url = info.get("rest")
    if not isinstance(url, str) or not url.startswith(("http://", "https://")):
        raise NodeFileError(f"{path} holds no REST URL (it should be written by `wmds run`)")
    ident, name = info.get("id"), info.get("name")
    expected = f"{ident} ({name})" if isinstance(ident, str) and isinstance(name, str) else ""
    if env_token is not None:
        return NodeTarget(url.rstrip("/"), env_token, f"${ENV_TOKEN}", path, expected)
    token = info.get(TOKEN_FIELD)
    if not valid_token(token):
        return NodeTarget(url.rstrip("/"), None, "", path, expected)
    return NodeTarget(url.rstrip("/"), str(token), str(path), path, expected)


def refusal_message(target: NodeTarget, how: str) -> str:
    """One line for a 401 from `target`: the node reached, which token it refused, and
    `how` to give the right one (e.g. "give its data directory with --node DIR")."""
    reached = f"node at {target.url}"
    if target.token is None:
        found = f" (found by {target.node_file}, which holds no token)" if target.node_file else ""
        return f"{reached} needs its token{found}: {how}, or set ${ENV_TOKEN}"
    expected = f" (node {target.expected})" if target.expected else ""
    if target.token_source.startswith("$"):
        what = f"the token in ${ENV_TOKEN}"
    elif target.node_file is not None and target.token_source == str(target.node_file):
        what = f"the token of {target.node_file}{expected}"
    else:
        what = "the token given"
    return (
        f"{reached} refused {what}: another node holds that address now, or its token is not"
        f" that one; {how}, or set ${ENV_TOKEN} to the 'token' of its node.json"
    )


# -- the Host header ---------------------------------------------------------------------------


def is_loopback_address(host: str) -> bool:
    """True for ``localhost`` and loopback IP literals (127.0.0.0/8, ::1)."""
    name = host.strip().strip("[]").lower().rstrip(".")
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def host_is_loopback(header: str) -> bool:
    """True when a ``Host`` header names this machine's loopback: ``localhost``, 127.x.y.z
    or ``[::1]``, with or without a port."""
    value = header.strip()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return False
        address, rest = value[1:end], value[end + 1 :]
        if rest and not (rest.startswith(":") and rest[1:].isdigit()):
            return False
        return is_loopback_address(address)
    if value.count(":") == 1:
        value, port = value.split(":")
        if not port.isdigit():
            return False
    return bool(value) and is_loopback_address(value)
