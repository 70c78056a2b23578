"""The `wmds` command as real processes: `python -m wmds run` nodes on 127.0.0.1 replicating
to each other, the client commands through their REST APIs (with causal contexts: `get
--context`, `put|rm --context`), signals, and error exits.

Argument checking is also tested in-process through `wmds.cli.main` (fast); every error is
one line on stderr, exit 2 for usage and 1 for runtime, and never a traceback.
"""

from __future__ import annotations

import json
import os
import queue
import random
import resource
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from tests.helpers import node_auth, node_token
from wmds.cli import DEFAULT_URL, item_path, main, node_target, node_url

TIMEOUT = 20.0


def private_net() -> list[str]:
    group = f"239.255.{random.randrange(256)}.{random.randrange(1, 255)}"
    return ["--group", group, "--port", str(40000 + random.randrange(20000))]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    """The environment of the processes: no default key or node outside the test's dir."""
    env = dict(os.environ)
    env["WMDS_CONFIG_DIR"] = str(tmp_path / "config")
    env.pop("WMDS_NODE", None)
    env.pop("WMDS_TEAM_KEY_FILE", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


Wmds = Callable[..., subprocess.CompletedProcess[str]]


@pytest.fixture
def wmds(env: dict[str, str], tmp_path: Path) -> Wmds:
    """``wmds("get", "--node", url, "team", "/k")``: one client command, run to its end."""

    def run(
        *args: str, stdin: str | None = None, extra_env: dict[str, str] | None = None
    ) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "wmds", *args],
            input=stdin,
            capture_output=True,
            text=True,
            env={**env, **(extra_env or {})},
            cwd=tmp_path,
            timeout=TIMEOUT,
        )

    return run


class NodeProcess:
    """A `wmds run` process; `start()` returns once it printed its REST URL. `data` is its
    data directory, `token` and `auth` its REST token and the header that carries it."""

    def __init__(
        self,
        args: list[str],
        env: dict[str, str],
        cwd: Path,
        *,
        open_files: tuple[int, int] | None = None,
    ) -> None:
        """`open_files`: the (soft, hard) RLIMIT_NOFILE the process starts with."""
        self.data = cwd / args[args.index("--data") + 1] if "--data" in args else cwd

        def limit() -> None:
            if open_files is not None:
                resource.setrlimit(resource.RLIMIT_NOFILE, open_files)

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "wmds", "run", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=cwd,
            preexec_fn=limit if open_files is not None else None,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stdout: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        self.url = ""
        self.stderr = ""

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.stdout.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def wait_serving(self) -> str:
        deadline = time.monotonic() + TIMEOUT
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            if line.startswith("REST "):
                self.url = line.split()[1]
                return self.url
        self.stop(signal.SIGKILL)
        raise AssertionError(f"wmds run did not serve; stderr:\n{self.stderr}")

    @property
    def token(self) -> str:
        return node_token(self.data)

    @property
    def auth(self) -> dict[str, str]:
        return node_auth(self.data)

    def stop(self, signum: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
        try:
            _, self.stderr = self.proc.communicate(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, self.stderr = self.proc.communicate()
            raise AssertionError("wmds run did not stop on a signal") from None
        return self.proc.returncode


@pytest.fixture
def spawn(env: dict[str, str], tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    started: list[NodeProcess] = []

    def start(*args: str) -> NodeProcess:
        process = NodeProcess(list(args), env, tmp_path)
        started.append(process)
        process.wait_serving()
        return process

    yield start
    for process in started:
        if process.proc.poll() is None:
            process.stop(signal.SIGKILL)


def until(check: Callable[[], bool], what: str, timeout: float = 8.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.1)


def one_line_error(result: subprocess.CompletedProcess[str], code: int, fragment: str) -> None:
    assert result.returncode == code, (result.stdout, result.stderr)
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert fragment in lines[0], lines[0]


# -- two real nodes -----------------------------------------------------------------------------


def test_two_nodes_replicate_through_the_cli(
    spawn: Callable[..., NodeProcess], wmds: Wmds, tmp_path: Path
) -> None:
    key_file = tmp_path / "team.key"
    made = wmds("keygen", str(key_file))
    assert made.returncode == 0, made.stderr
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    net = private_net()
    common = [*net, "--rest", "127.0.0.1:0", "--team-key", str(key_file)]
    alpha = spawn("--name", "alpha", "--role", "operator", "--data", "a", *common)
    bravo = spawn(
        "--name", "bravo", "--data", "b", "--topics", "team,pois", "--sync", "normal", *common
    )

    info = json.loads((tmp_path / "a" / "node.json").read_text())
    assert info["name"] == "alpha" and info["rest"] == alpha.url
    assert info["id"].startswith("alpha-")
    assert json.loads((tmp_path / "b" / "node.json").read_text())["rest"] == bravo.url

    put = wmds(
        "put", "--node", "a", "team", "/nodes/o1/location", '{"x": 1.5, "b": {"$bytes": "AQ=="}}'
    )
    assert put.returncode == 0, put.stderr
    assert put.stdout.strip() == f"team /nodes/o1/location = {info['id']}:1"

    def replicated() -> bool:
        got = wmds(  # a URL: the token comes from WMDS_TOKEN
            "get", "--node", bravo.url, "team", "nodes/o1/location",
            extra_env={"WMDS_TOKEN": bravo.token},
        )  # fmt: skip
        return got.returncode == 0 and json.loads(got.stdout) == {"x": 1.5, "b": {"$bytes": "AQ=="}}

    until(replicated, "bravo has alpha's write")
    full = json.loads(wmds("get", "--node", "b", "--json", "team", "/nodes/o1/location").stdout)
    assert full["dot"] == f"{info['id']}:1" and len(full["siblings"]) == 1
    keys = wmds("keys", "--node", "b", "team", "--prefix", "/nodes")
    assert keys.stdout.splitlines() == ["/nodes/o1/location"]
    from_stdin = wmds("put", "--node", "a", "--json", "team", "/notes/n1", "-", stdin='{"t": "hi"}')
    assert json.loads(from_stdin.stdout)["value"] == {"t": "hi"}, from_stdin.stderr

    # watch on bravo sees writes made on alpha, one JSON line each, until Ctrl-C.
    watcher = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wmds",
            "watch",
            "--node",
            str(bravo.data),
            "team",
            "--prefix",
            "/pois",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        lines: queue.Queue[str] = queue.Queue()

        def read() -> None:
            assert watcher.stdout is not None
            for line in watcher.stdout:
                lines.put(line)

        threading.Thread(target=read, daemon=True).start()
        event = None
        for attempt in range(40):  # until the watch is connected and a write shows up
            wmds("put", "--node", "a", "team", f"/pois/p{attempt}", '{"label": "door"}')
            try:
                event = json.loads(lines.get(timeout=0.3))
                break
            except queue.Empty:
                continue
        assert event is not None, "the watch saw no write"
        assert event["topic"] == "team" and event["key"].startswith("/pois/p")
        assert event["value"] == {"label": "door"} and event["local"] is False
    finally:
        watcher.send_signal(signal.SIGINT)
        _, watch_err = watcher.communicate(timeout=TIMEOUT)
    assert watcher.returncode == 0, watch_err
    assert "Traceback" not in watch_err

    status = wmds("status", "--node", "b")
    assert status.returncode == 0, status.stderr
    assert "sealed with team key" in status.stdout
    assert info["id"] in status.stdout and "pois caught up" in status.stdout

    def caught_up() -> bool:  # once alpha's next beacon announces its latest writes
        return "team caught up" in wmds("status", "--node", "b").stdout

    until(caught_up, "bravo shows team caught up with alpha")
    as_json = json.loads(wmds("status", "--node", "b", "--json").stdout)
    assert [peer["id"] for peer in as_json["peers"]] == [info["id"]]
    assert as_json["insecure"] is False

    removed = wmds("rm", "--node", "b/node.json", "team", "/nodes/o1/location")
    assert removed.returncode == 0, removed.stderr

    def deleted_on_alpha() -> bool:
        got = wmds("get", "--node", "a", "team", "/nodes/o1/location")
        return got.returncode == 1 and "not held" in got.stderr

    until(deleted_on_alpha, "alpha sees the delete")

    for process in (alpha, bravo):
        assert process.stop(signal.SIGTERM) == 0, process.stderr
        assert "Traceback" not in process.stderr
        assert "stopped" in process.stderr


def context_of(result: subprocess.CompletedProcess[str]) -> str:
    """The token of `wmds get --context`: its last stdout line, 'context: TOKEN'."""
    label, _, token = result.stdout.splitlines()[-1].partition(": ")
    assert label == "context" and token, result.stdout
    return token


def test_contexts_through_the_cli(spawn: Callable[..., NodeProcess], wmds: Wmds) -> None:
    spawn("--name", "ctx", "--data", "ctx", "--insecure", "--rest", "127.0.0.1:0", *private_net())
    node = ["--node", "ctx"]
    assert wmds("put", *node, "team", "/k", '{"v": 1}').returncode == 0
    read = wmds("get", *node, "--context", "team", "/k")
    assert read.returncode == 0, read.stderr
    assert read.stdout.splitlines()[0] == '{"v":1}' and len(read.stdout.splitlines()) == 2
    token = context_of(read)
    as_json = json.loads(wmds("get", *node, "--json", "--context", "team", "/k").stdout)
    assert as_json["context"] == token

    # Someone writes meanwhile; a write with the old context keeps both, and says so.
    assert wmds("put", *node, "team", "/k", '{"v": 2}').returncode == 0
    kept = wmds("put", *node, "--context", token, "team", "/k", '{"v": 3}')
    assert kept.returncode == 0, kept.stderr
    ctx_id = json.loads(wmds("status", *node, "--json").stdout)["id"]
    assert kept.stdout.strip() == f"team /k = {ctx_id}:3"  # the version it wrote
    assert kept.stderr.strip().splitlines() == [
        "wmds put: warning: /k now holds 2 versions (someone changed it meanwhile);"
        " `wmds get --json` shows them all"
    ]
    both = wmds("get", *node, "--context", "team", "/k")
    assert "2 concurrent versions" in both.stderr
    siblings = json.loads(wmds("get", *node, "--json", "team", "/k").stdout)["siblings"]
    assert sorted(s["value"]["v"] for s in siblings) == [2, 3]

    # A write with the context of a read of both resolves the conflict, silently.
    merged = wmds("put", *node, "--context", context_of(both), "team", "/k", '{"v": 23}')
    assert merged.returncode == 0 and merged.stderr == "", merged.stderr
    assert len(json.loads(wmds("get", *node, "--json", "team", "/k").stdout)["siblings"]) == 1

    # rm with an old context keeps a version written meanwhile, and says so.
    old = context_of(wmds("get", *node, "--context", "team", "/k"))
    assert wmds("put", *node, "team", "/k", '{"v": 4}').returncode == 0
    removed = wmds("rm", *node, "--context", old, "team", "/k")
    assert removed.returncode == 0, removed.stderr
    assert removed.stdout.strip() == f"team /k deleted ({ctx_id}:6)"
    assert "wmds rm: warning: /k still holds 1 live version(s)" in removed.stderr
    assert len(removed.stderr.strip().splitlines()) == 1
    left = json.loads(wmds("get", *node, "--json", "team", "/k").stdout)["siblings"]
    assert sorted(json.dumps(s["value"]) for s in left) == ["null", '{"v": 4}']

    # A key not held: exit 1, but the context is printed, and keeps a concurrent creation.
    missing = wmds("get", *node, "--context", "team", "/new")
    one_line_error(missing, 1, "not held")
    fresh = context_of(missing)
    assert wmds("put", *node, "team", "/new", '{"by": "other"}').returncode == 0
    created = wmds("put", *node, "--context", fresh, "team", "/new", '{"by": "me"}')
    assert created.returncode == 0 and "now holds 2 versions" in created.stderr

    # Bad tokens: the node's one-line error, exit 1, nothing written.
    one_line_error(
        wmds("put", *node, "--context", "garbage", "team", "/k", "{}"), 1, "not a context token"
    )
    one_line_error(wmds("rm", *node, "--context", fresh, "team", "/k"), 1, "another item")
    one_line_error(wmds("put", *node, "--context", "", "team", "/k", "{}"), 1, "is empty")
    after = json.loads(wmds("get", *node, "--json", "team", "/k").stdout)["siblings"]
    assert after == left


def test_an_insecure_node_says_so_and_stops_on_sigint(
    spawn: Callable[..., NodeProcess], wmds: Wmds, tmp_path: Path
) -> None:
    node = spawn(
        "--name", "loud", "--data", "loud", "--insecure", "--rest", "127.0.0.1:0", *private_net()
    )
    status = wmds("status", "--node", str(tmp_path / "loud"))
    assert status.returncode == 0, status.stderr
    assert status.stdout.startswith("!!! INSECURE")
    assert node.stop(signal.SIGINT) == 0
    assert "INSECURE" in node.stderr and "Traceback" not in node.stderr
    # Restarted on the same data directory, it is the same node.
    again = spawn(
        "--name", "loud", "--data", "loud", "--insecure", "--rest", "127.0.0.1:0", *private_net()
    )
    info = json.loads((tmp_path / "loud" / "node.json").read_text())
    status = wmds("status", "--node", again.url, "--json", extra_env={"WMDS_TOKEN": again.token})
    assert json.loads(status.stdout)["id"] == info["id"]
    assert again.stop() == 0


# -- the REST token ---------------------------------------------------------------------------


def test_the_token_is_private_and_kept_across_restarts(
    spawn: Callable[..., NodeProcess], tmp_path: Path
) -> None:
    args = ("--name", "tok", "--data", "tok", "--insecure", "--rest", "127.0.0.1:0")
    first = spawn(*args, *private_net())
    node_file = tmp_path / "tok" / "node.json"
    assert stat.S_IMODE(node_file.stat().st_mode) == 0o600
    token = first.token
    assert len(token) >= 43  # 32 random bytes, base64url
    assert first.stop() == 0
    node_file.chmod(0o644)  # as an older version left it: the next start makes it private
    again = spawn(*args, *private_net())
    assert again.token == token
    assert stat.S_IMODE(node_file.stat().st_mode) == 0o600
    assert not list((tmp_path / "tok").glob(".node.json*"))
    response = httpx.get(f"{again.url}/api/v1/topics", headers=again.auth, timeout=5)
    assert response.status_code == 200
    other = spawn(
        "--name", "tok2", "--data", "tok2", "--insecure", "--rest", "127.0.0.1:0", *private_net()
    )
    assert other.token != token


def test_clients_need_the_token_and_say_how_to_give_it(
    spawn: Callable[..., NodeProcess], wmds: Wmds, tmp_path: Path
) -> None:
    net = private_net()
    alpha = spawn("--name", "alpha", "--data", "a", "--insecure", "--rest", "127.0.0.1:0", *net)
    bravo = spawn("--name", "bravo", "--data", "b", "--insecure", "--rest", "127.0.0.1:0", *net)
    url = alpha.url

    # By the data directory (or its node.json) the token is found; by a bare URL it is not.
    assert wmds("put", "--node", "a", "team", "/t", '{"v": 1}').returncode == 0
    assert wmds("get", "--node", "a/node.json", "team", "/t").stdout.strip() == '{"v":1}'
    bare = wmds("get", "--node", url, "team", "/t")
    one_line_error(bare, 1, f"node at {url} needs its token")
    assert "--node DIR" in bare.stderr and "WMDS_TOKEN" in bare.stderr
    # $WMDS_TOKEN gives it with a URL, and wins over the file's when set.
    with_env = wmds("get", "--node", url, "team", "/t", extra_env={"WMDS_TOKEN": alpha.token})
    assert with_env.returncode == 0, with_env.stderr
    wrong = wmds("status", "--node", "a", extra_env={"WMDS_TOKEN": bravo.token})
    one_line_error(wrong, 1, f"node at {url} refused the token in $WMDS_TOKEN")
    # A node.json whose address another node holds now: the message names both.
    moved = tmp_path / "moved"
    moved.mkdir()
    info = json.loads((tmp_path / "a" / "node.json").read_text())
    (moved / "node.json").write_text(json.dumps({**info, "rest": bravo.url}))
    stale = wmds("keys", "--node", str(moved), "team")
    one_line_error(stale, 1, f"node at {bravo.url} refused the token of {moved / 'node.json'}")
    assert f"(node {info['id']} (alpha))" in stale.stderr and "--node DIR" in stale.stderr
    # The watch stream needs it too.
    one_line_error(wmds("watch", "--node", url, "team"), 1, "needs its token")
    # No command reached the node without the token: nothing was written by them.
    keys = wmds("keys", "--node", "a", "team")
    assert keys.stdout.split() == ["/t"], keys.stderr


def test_the_rest_api_refuses_requests_without_the_token(
    spawn: Callable[..., NodeProcess],
) -> None:
    node = spawn(
        "--name", "gate", "--data", "g", "--insecure", "--rest", "127.0.0.1:0", *private_net()
    )
    api = f"{node.url}/api/v1"
    routes = [  # one of each kind: node, topics, keys, items, watch, subscriptions
        ("GET", f"{api}/node", None),
        ("GET", f"{api}/topics", None),
        ("GET", f"{api}/topics/team/keys", None),
        ("GET", f"{api}/topics/team/items/k", None),
        ("PUT", f"{api}/topics/team/items/k", {"v": 1}),
        ("DELETE", f"{api}/topics/team/items/k", None),
        ("GET", f"{api}/topics/team/watch", None),
        ("POST", f"{api}/subscriptions", {"topic": "extra"}),
        ("DELETE", f"{api}/subscriptions/team", None),
        ("GET", f"{node.url}/docs", None),
    ]
    wrong = {"Authorization": "Bearer " + "x" * 43}
    for headers in ({}, wrong, {"Authorization": node.token}):  # none, wrong, no scheme
        for method, url, body in routes:
            response = httpx.request(method, url, json=body, headers=headers, timeout=5)
            assert response.status_code == 401, (method, url, response.text)
            assert list(response.json()) == ["error"] and "\n" not in response.json()["error"]
            assert response.headers["www-authenticate"] == "Bearer"
    assert "token" in httpx.get(f"{api}/node", timeout=5).json()["error"]
    assert "wrong token" in httpx.get(f"{api}/node", headers=wrong, timeout=5).json()["error"]
    schema = httpx.get(f"{node.url}/openapi.json", timeout=5)  # the only open route
    assert schema.status_code == 200
    assert schema.json()["components"]["securitySchemes"]["nodeToken"]["scheme"] == "bearer"
    # Nothing of those requests was done, and the open schema tells nothing of the node.
    info = httpx.get(f"{api}/node", headers=node.auth, timeout=5).json()
    assert info["id"] not in schema.text and node.token not in schema.text
    assert info["topics"] == [] and info["subscribe_all"] is True
    assert httpx.get(f"{api}/topics/team/keys", headers=node.auth, timeout=5).json()["keys"] == []


def test_watch_says_why_the_node_closed_it(
    spawn: Callable[..., NodeProcess], env: dict[str, str], tmp_path: Path
) -> None:
    node = spawn(
        "--name", "w", "--data", "w", "--insecure", "--rest", "127.0.0.1:0", *private_net()
    )
    watcher = subprocess.Popen(
        [sys.executable, "-m", "wmds", "watch", "--node", "w", "team"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        until(lambda: httpx.get(f"{node.url}/api/v1/node", headers=node.auth, timeout=5).json()[
            "rest"]["watch_streams"] == 1, "the watch is open")  # fmt: skip
        assert node.stop(signal.SIGTERM) == 0
        _, err = watcher.communicate(timeout=TIMEOUT)
    finally:
        if watcher.poll() is None:
            watcher.kill()
    assert watcher.returncode == 1
    assert err.strip().splitlines() == [
        f"wmds watch: error: the node at {node.url} closed the watch: the node is stopping"
    ]


def test_a_loopback_node_refuses_other_hosts(spawn: Callable[..., NodeProcess]) -> None:
    """DNS rebinding: a page of evil.example whose name now resolves to 127.0.0.1."""
    node = spawn(
        "--name", "dns", "--data", "d", "--insecure", "--rest", "127.0.0.1:0", *private_net()
    )
    port = node.url.rsplit(":", 1)[1]
    url = f"{node.url}/api/v1/topics"
    for host in ("evil.example", f"evil.example:{port}", "10.0.0.5", f"127.0.0.1.evil:{port}"):
        refused = httpx.get(url, headers={**node.auth, "Host": host}, timeout=5)
        assert refused.status_code == 421, (host, refused.text)
        assert "DNS rebinding" in refused.json()["error"] and list(refused.json()) == ["error"]
    for host in (
        f"127.0.0.1:{port}",
        f"localhost:{port}",
        "localhost",
        f"[::1]:{port}",
        "127.1.2.3",
    ):
        assert httpx.get(url, headers={**node.auth, "Host": host}, timeout=5).status_code == 200
    assert (
        httpx.get(f"{node.url}/openapi.json", headers={"Host": "evil.example"}).status_code == 421
    )


def test_status_says_loudly_when_rest_is_not_on_loopback(
    spawn: Callable[..., NodeProcess], wmds: Wmds
) -> None:
    node = spawn(
        "--name", "wide", "--data", "w", "--insecure", "--rest", "0.0.0.0:0", *private_net()
    )
    port = node.url.rsplit(":", 1)[1]
    status = wmds("status", "--node", "w")
    assert status.returncode == 0, status.stderr
    warning = (
        f"!!! REST is served on 0.0.0.0:{port}, not on loopback: anyone who can reach that"
        " address and holds the token can read and write this node's world model !!!"
    )
    assert warning in status.stdout.splitlines()
    assert node.stop() == 0
    assert f"warning: REST is served on http://0.0.0.0:{port}, not on loopback" in node.stderr
    loopback = spawn(
        "--name", "near", "--data", "n", "--insecure", "--rest", "127.0.0.1:0", *private_net()
    )
    assert "not on loopback" not in wmds("status", "--node", "n").stdout
    assert loopback.stop() == 0


def test_runtime_failures_of_run_are_one_line(wmds: Wmds, tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        busy = wmds(
            "run",
            "--name",
            "x",
            "--data",
            "x",
            "--insecure",
            "--rest",
            f"127.0.0.1:{port}",
            *private_net(),
        )
    assert busy.returncode == 1
    assert "Traceback" not in busy.stderr
    assert busy.stderr.strip().splitlines()[-1].startswith("wmds run: error: cannot serve REST")
    missing = wmds("run", "--name", "x", "--data", "x", "--team-key", str(tmp_path / "nope"))
    one_line_error(missing, 1, "does not exist")


def test_an_unreachable_node_is_one_line_and_exit_1(wmds: Wmds) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    result = wmds("get", "--node", url, "team", "/k")
    one_line_error(result, 1, f"cannot reach node at {url}: is `wmds run` running?")


def test_bad_arguments_in_a_real_process(wmds: Wmds) -> None:
    one_line_error(wmds("run", "--name", "x", "--port", "99999"), 2, "--port")
    one_line_error(wmds("put", "team", "/k", "{nope"), 2, "not valid JSON")


def test_keygen_refuses_to_overwrite(wmds: Wmds, tmp_path: Path) -> None:
    path = tmp_path / "k" / "team.key"
    assert wmds("keygen", str(path)).returncode == 0
    one_line_error(wmds("keygen", str(path)), 1, "already exists")
    assert wmds("keygen", str(path), "--force").returncode == 0


# -- in-process ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        ([], "required"),
        (["frob"], "wmds: error: argument COMMAND: invalid choice"),
        (["run"], "--name"),
        (["run", "--name", "x", "--port", "0"], "port 0 is not in 1..65535"),
        (["run", "--name", "x", "--topics", "Bad"], "lower-case"),
        (["run", "--name", "x", "--rest", "somewhere"], "HOST:PORT"),
        (["run", "--name", "x", "--budget", "fast"], "byte rate"),
        (["run", "--name", "x", "--sync", "fast"], "invalid choice"),
        (["run", "--name", "x", "--team-key", "f", "--insecure"], "not allowed with"),
        (["run", "--name", "x", "--group", "1.2.3.4"], "not a multicast address"),
        (["run", "--name", "x", "--iface", "0.0.0.0"], "unicast address of one interface"),
        (["put", "team", "/k", "[1]"], "must be a JSON object"),
        (["put", "team", "/k"], "required"),
        (["get", "BAD", "k"], "lower-case"),
        (["get", "team", "a//b"], "empty segment"),
        (["keys", "team", "--prefix", "a b"], "may hold only"),
        (["get", "--node", "no-such-dir", "team", "k"], "neither a URL"),
        (["put", "--context", "tok en", "team", "k", "{}"], "not a context token"),
        (["rm", "--context", "tökén", "team", "k"], "not a context token"),
        (["put", "--context"], "expected one argument"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(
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
    assert err.startswith("wmds") and ": error: " in err
    assert fragment in err


def test_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    assert "wmds run" in capsys.readouterr().out
    assert main(["run", "--help"]) == 0
    out = capsys.readouterr().out
    for option in (
        "--name",
        "--rest",
        "--team-key",
        "--insecure",
        "--budget",
        "--topics",
        "--sync",
    ):
        assert option in out
    assert main(["get", "--help"]) == 0
    out = capsys.readouterr().out
    assert "WMDS_NODE" in out and "--context" in out and "context: TOKEN" in out
    for command in ("put", "rm"):
        assert main([command, "--help"]) == 0
        assert "--context TOKEN" in capsys.readouterr().out


def test_where_clients_find_the_node(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert node_url(None, {}) == DEFAULT_URL
    assert node_url("http://127.0.0.1:9/", {}) == "http://127.0.0.1:9"
    assert node_url(None, {"WMDS_NODE": "http://127.0.0.1:8"}) == "http://127.0.0.1:8"
    data = tmp_path / "data"
    data.mkdir()
    (data / "node.json").write_text(json.dumps({"rest": "http://127.0.0.1:7"}))
    assert node_url(str(data), {}) == "http://127.0.0.1:7"
    assert node_url(str(data / "node.json"), {}) == "http://127.0.0.1:7"
    assert node_url(None, {"WMDS_NODE": str(data)}) == "http://127.0.0.1:7"
    (tmp_path / "node.json").write_text(json.dumps({"rest": "http://127.0.0.1:6"}))
    assert node_url(None, {}) == "http://127.0.0.1:6"
    # The token: the node.json's, unless $WMDS_TOKEN is set; a URL has none of its own.
    token, other = "t" * 43, "o" * 43
    (data / "node.json").write_text(json.dumps({"rest": "http://127.0.0.1:7", "token": token}))
    assert node_target(str(data), {}).token == token
    assert node_target(str(data), {"WMDS_TOKEN": other}).token == other
    assert node_target("http://127.0.0.1:7", {}).token is None
    assert node_target("http://127.0.0.1:7", {"WMDS_TOKEN": other}).token == other
    assert node_target(None, {}).token is None  # ./node.json holds none


def test_item_paths_keep_every_key_addressable() -> None:
    assert item_path("team", "/nodes/o1/location") == "/api/v1/topics/team/items/nodes/o1/location"
    assert item_path("team", "/a/./b/../c:d@e+f=g~h") == (
        "/api/v1/topics/team/items/a/%2E/b/%2E%2E/c:d@e+f=g~h"
    )
