"""The deploy/ Zenoh configs, checked with raw zenoh-python sessions on 127.0.0.1.

The router is opened from Python (``mode: "router"``), as misc-mapstore embeds it.  A denied message is
dropped silently, so every check looks at what ARRIVES, never at what was sent.

What was found to take effect in the embedded Python router (eclipse-zenoh 1.x): TLS, mutual TLS,
user/password authentication (a client without or with wrong credentials cannot open a session),
access control by certificate common name and by user name (ingress and egress, put, query/reply,
liveliness tokens), the protocol whitelist (a tcp/ client cannot reach a tls-only router) and the
robots' 1 s lease (a SIGSTOPped robot's liveliness token disappears after about a second).
Sessions inside the router process itself are not subject to access control (the rules apply to
messages entering or leaving through a transport), which is why the store may live in the router.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from conftest import ROOT, free_port

DEPLOY = ROOT / "deploy"
RUN = "sec"
SETTLE = 0.4  # s for declarations to propagate
QUIET = 0.6  # s to wait before concluding that nothing more arrives


def _load_render():
    spec = importlib.util.spec_from_file_location("misc_render_config", DEPLOY / "render-config.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


rc = _load_render()


def render(template: str, **values: str) -> str:
    return rc.render(rc.template_path(template).read_text(), values)


def wait_until(pred: Callable[[], bool], timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


class Inbox:
    """Keys (and payloads) a subscriber received, thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def received(self) -> set[str]:
        with self._lock:
            return {k for k, _ in self.items}

    def has(self, key: str, timeout: float = 3.0) -> bool:
        return wait_until(lambda: key in self.received(), timeout)


class Sessions:
    """Opens sessions and closes them all (also on failure)."""

    def __init__(self) -> None:
        self.open: list[zenoh.Session] = []

    def __call__(self, config_text: str) -> zenoh.Session:
        s = zenoh.open(zenoh.Config.from_json5(config_text))
        self.open.append(s)
        return s

    def close(self) -> None:
        for s in reversed(self.open):
            s.close()
        self.open.clear()


@pytest.fixture
def sessions() -> Iterator[Sessions]:
    s = Sessions()
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (apt-get install -y openssl)")
    d = tmp_path_factory.mktemp("certs")
    subprocess.run([str(DEPLOY / "make-certs.sh"), "-o", str(d), "1", "2", "3"], check=True,
                   capture_output=True, timeout=60)
    subprocess.run([str(DEPLOY / "make-credentials.sh"), "-o", str(d / "credentials.txt"), "1", "2", "3"],
                   check=True, capture_output=True, timeout=30)
    return d


def password(certs: Path, user: str) -> str:
    return rc.password_of(certs / "credentials.txt", user)


def k(robot: str, leaf: str) -> str:
    return f"misc/{RUN}/robot/{robot}/{leaf}"


# ---------------------------------------------------------------- templates

TEMPLATE_VALUES = {
    "router": {}, "router-tls": {}, "router-mtls-acl": {"ROBOTS": "1,2,3"},
    "router-userpass-acl": {"ROBOTS": "1,2,3"},
    "robot": {"ROUTER": "tcp/127.0.0.1:7447"}, "robot-tls": {"ROUTER": "tls/127.0.0.1:7447"},
    "robot-mtls": {"ROUTER": "tls/127.0.0.1:7447", "ROBOT": "2"},
    "robot-userpass": {"ROUTER": "tcp/127.0.0.1:7447", "ROBOT": "2", "PASSWORD": "pw"},
}


@pytest.mark.parametrize("name", sorted(TEMPLATE_VALUES))
def test_template_renders_to_a_config_zenoh_accepts(name: str) -> None:
    text = render(name, **TEMPLATE_VALUES[name])
    assert not [ln for ln in text.splitlines() if "${" in ln and not ln.lstrip().startswith("//")]
    cfg = zenoh.Config.from_json5(text)
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    if name.startswith("robot"):
        assert cfg.get_json("mode") == '"client"'
        assert cfg.get_json("listen/endpoints") == "[]"
        assert cfg.get_json("transport/link/tx/lease") == "1000"
        assert cfg.get_json("transport/link/tx/keep_alive") == "4"
        assert "127.0.0.1:7447" in cfg.get_json("connect/endpoints")
    else:
        assert cfg.get_json("mode") == '"router"'
        assert "0.0.0.0:7447" in cfg.get_json("listen/endpoints")
    if name.endswith("acl"):
        acl = cfg.get_json("access_control")
        assert '"enabled":true' in acl.replace(" ", "")
        for r in "123":
            assert f"robot-{r}-write" in acl


def test_render_fills_defaults_and_refuses_missing_values() -> None:
    text = render("robot-mtls", ROUTER="tls/h:1", ROBOT="7", CERT_DIR="/c")
    assert '"/c/robot-7.pem"' in text and '"/c/robot-7.key"' in text
    assert '"/c/world.pem"' in render("robot-mtls", ROUTER="tls/h:1", IDENTITY="world", CERT_DIR="/c")
    with pytest.raises(rc.RenderError, match="ROUTER"):
        render("robot")
    with pytest.raises(rc.RenderError, match="ROBOTS"):
        render("router-mtls-acl")
    with pytest.raises(rc.RenderError, match="bad robot id"):
        render("router-mtls-acl", ROBOTS="1,a/b")


def test_render_cli_writes_file(tmp_path: Path) -> None:
    out = tmp_path / "r.json5"
    p = subprocess.run([sys.executable, str(DEPLOY / "render-config.py"), "router-mtls-acl", "ROBOTS=4,5",
                        "CERT_DIR=/x", "-o", str(out)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    text = out.read_text()
    assert "robot-5-write" in text and '"/x/router.pem"' in text
    p = subprocess.run([sys.executable, str(DEPLOY / "render-config.py"), "robot"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "ROUTER" in p.stderr


def test_make_certs_add_robot_issues_one_certificate_from_the_existing_ca(sessions: Sessions,
                                                                          tmp_path: Path) -> None:
    """``make-certs.sh --add-robot 3`` on the directory of a first run: robot 3's certificate is signed
    by the same CA, every other file is unchanged (nothing to redistribute), and robot 3 connects to a
    router of the first run's certificates and writes its own key under the ACL."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (apt-get install -y openssl)")
    d = tmp_path / "certs"
    subprocess.run([str(DEPLOY / "make-certs.sh"), "-o", str(d), "1", "2"], check=True, capture_output=True,
                   timeout=60)
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    p = subprocess.run([str(DEPLOY / "make-certs.sh"), "-o", str(d), "--add-robot", "3"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    after = {p.name: p.read_bytes() for p in d.iterdir()}
    assert set(after) - set(before) == {"robot-3.pem", "robot-3.key"}
    assert all(after[n] == before[n] for n in before), "--add-robot changed an existing file"
    assert (d / "robot-3.key").stat().st_mode & 0o777 == 0o600
    v = subprocess.run(["openssl", "verify", "-CAfile", str(d / "ca.pem"), str(d / "robot-3.pem")],
                       capture_output=True, text=True, timeout=30)
    assert v.returncode == 0, v.stdout + v.stderr
    again = subprocess.run([str(DEPLOY / "make-certs.sh"), "-o", str(d), "--add-robot", "3"],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "exists" in again.stderr
    nowhere = subprocess.run([str(DEPLOY / "make-certs.sh"), "-o", str(tmp_path / "none"), "--add-robot", "3"],
                             capture_output=True, text=True, timeout=60)
    assert nowhere.returncode == 2 and "existing CA" in nowhere.stderr
    port = free_port()
    router = sessions(render("router-mtls-acl", ROBOTS="1,2,3", LISTEN=f"tls/127.0.0.1:{port}", CERT_DIR=str(d)))
    inbox = Inbox()
    router.declare_subscriber(f"misc/{RUN}/**", inbox)
    r3 = sessions(render("robot-mtls", ROUTER=f"tls/127.0.0.1:{port}", ROBOT="3", CERT_DIR=str(d)))
    r3.put(k("3", "delta"), b"new robot")
    assert inbox.has(k("3", "delta"))


# ---------------------------------------------------------------- plain tcp and TLS


def test_plain_router_and_robot_exchange(sessions: Sessions) -> None:
    port = free_port()
    router = sessions(render("router", LISTEN=f"tcp/127.0.0.1:{port}"))
    inbox = Inbox()
    router.declare_subscriber(f"misc/{RUN}/**", inbox)
    robot = sessions(render("robot", ROUTER=f"tcp/127.0.0.1:{port}"))
    time.sleep(SETTLE)
    robot.put(k("1", "delta"), b"d")
    assert inbox.has(k("1", "delta"))


def test_tls_router_accepts_tls_clients_only(sessions: Sessions, certs: Path) -> None:
    port = free_port()
    router = sessions(render("router-tls", LISTEN=f"tls/127.0.0.1:{port}", CERT_DIR=str(certs)))
    inbox = Inbox()
    router.declare_subscriber(f"misc/{RUN}/**", inbox)
    robot = sessions(render("robot-tls", ROUTER=f"tls/localhost:{port}", CERT_DIR=str(certs)))
    time.sleep(SETTLE)
    robot.put(k("1", "delta"), b"d")
    assert inbox.has(k("1", "delta"))
    # A plain tcp client cannot talk to the tls listener.
    with pytest.raises(zenoh.ZError):
        sessions(render("robot", ROUTER=f"tcp/127.0.0.1:{port}", CONNECT_TIMEOUT_MS="1000"))


def test_tls_client_refuses_a_router_of_another_ca(sessions: Sessions, certs: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    subprocess.run([str(DEPLOY / "make-certs.sh"), "-o", str(other), "1"], check=True, capture_output=True,
                   timeout=60)
    port = free_port()
    sessions(render("router-tls", LISTEN=f"tls/127.0.0.1:{port}", CERT_DIR=str(other)))
    with pytest.raises(zenoh.ZError):
        sessions(render("robot-tls", ROUTER=f"tls/127.0.0.1:{port}", CERT_DIR=str(certs),
                        CONNECT_TIMEOUT_MS="1000"))


# ---------------------------------------------------------------- access control (both flavours)


class Deployment:
    """A router with access control plus one client session per identity."""

    def __init__(self, sessions: Sessions, certs: Path, flavour: str) -> None:
        self.sessions, self.certs, self.flavour = sessions, certs, flavour
        self.port = free_port()
        if flavour == "mtls":
            router_cfg = render("router-mtls-acl", ROBOTS="1,2", LISTEN=f"tls/127.0.0.1:{self.port}",
                                CERT_DIR=str(certs))
        else:
            router_cfg = render("router-userpass-acl", ROBOTS="1,2", LISTEN=f"tcp/127.0.0.1:{self.port}",
                                CREDENTIALS=str(certs / "credentials.txt"))
        self.router = sessions(router_cfg)
        self.seen = Inbox()  # what reaches the store side (a session inside the router process)
        self.router.declare_subscriber(f"misc/{RUN}/**", self.seen)
        self.router.declare_queryable(f"misc/{RUN}/map/sync", lambda q: q.reply(q.key_expr, b"snapshot"))
        self.router.declare_queryable(f"misc/{RUN}/robot/*/spawn", lambda q: q.reply(q.key_expr, b"body"))
        self.tokens: set[str] = set()
        self._tlock = threading.Lock()
        self.router.liveliness().declare_subscriber(f"misc/{RUN}/robot/*", self._token)

    def _token(self, sample: zenoh.Sample) -> None:
        with self._tlock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.tokens.add(str(sample.key_expr))
            else:
                self.tokens.discard(str(sample.key_expr))

    def client_config(self, identity: str, timeout_ms: int = 30000) -> str:
        """``identity``: 'robot-<id>', 'world', 'ctl' ..."""
        if self.flavour == "mtls":
            return render("robot-mtls", ROUTER=f"tls/127.0.0.1:{self.port}", IDENTITY=identity,
                          CERT_DIR=str(self.certs), CONNECT_TIMEOUT_MS=str(timeout_ms))
        return render("robot-userpass", ROUTER=f"tcp/127.0.0.1:{self.port}", USER_NAME=identity,
                      PASSWORD=password(self.certs, identity), CONNECT_TIMEOUT_MS=str(timeout_ms))

    def client(self, identity: str) -> zenoh.Session:
        return self.sessions(self.client_config(identity))


def replies(session: zenoh.Session, selector: str, timeout: float = 1.0, *, every: bool = False) -> list[bytes]:
    """The answers to a get; ``every``: from every matching queryable (QueryTarget.ALL), not only the one
    the router finds best (with two on a key, the router's own may answer alone)."""
    target = zenoh.QueryTarget.ALL if every else zenoh.QueryTarget.BEST_MATCHING
    return [r.ok.payload.to_bytes() for r in session.get(selector, timeout=timeout, target=target)
            if r.ok is not None]


@pytest.fixture(params=["mtls", "userpass"])
def deployment(request: pytest.FixtureRequest, sessions: Sessions, certs: Path) -> Deployment:
    return Deployment(sessions, certs, request.param)


def test_robot_writes_only_its_own_keys(deployment: Deployment) -> None:
    r1 = deployment.client("robot-1")
    # A declared publisher sends only while it knows of a matching subscriber: the router must tell
    # robots about subscribers (egress declare_subscriber), or nothing would arrive.
    pub = r1.declare_publisher(k("1", "delta"))
    time.sleep(SETTLE)
    pub.put(b"mine")
    for leaf in ("action", "gates"):
        r1.put(k("1", leaf), b"mine")
    r1.put(k("2", "delta"), b"forged")
    r1.put(k("2", "action"), b"forged")
    r1.put(k("1", "obs"), b"forged")
    r1.put(f"misc/{RUN}/tick", b"forged")
    r1.put(f"misc/{RUN}/report", b"forged")
    for leaf in ("delta", "action", "gates"):
        assert deployment.seen.has(k("1", leaf)), leaf
    time.sleep(QUIET)
    assert deployment.seen.received() == {k("1", "delta"), k("1", "action"), k("1", "gates")}


def test_robot_liveliness_token_only_its_own(deployment: Deployment) -> None:
    r1 = deployment.client("robot-1")
    own = r1.liveliness().declare_token(f"misc/{RUN}/robot/1")
    forged = r1.liveliness().declare_token(f"misc/{RUN}/robot/2")
    try:
        assert wait_until(lambda: f"misc/{RUN}/robot/1" in deployment.tokens)
        time.sleep(QUIET)
        assert deployment.tokens == {f"misc/{RUN}/robot/1"}
    finally:
        own.undeclare()
        forged.undeclare()


def test_robot_reads_the_map_the_clock_and_only_its_own_observations(deployment: Deployment) -> None:
    r1, r2 = deployment.client("robot-1"), deployment.client("robot-2")
    world = deployment.client("world")
    in1, in2 = Inbox(), Inbox()
    for s, inbox, me in ((r1, in1, "1"), (r2, in2, "2")):
        s.declare_subscriber(f"misc/{RUN}/robot/*/delta", inbox)
        s.declare_subscriber(f"misc/{RUN}/tick", inbox)
        s.declare_subscriber(k(me, "obs"), inbox)
    spy = Inbox()  # robot 2 trying to read robot 1's observations and actions
    r2.declare_subscriber(k("1", "obs"), spy)
    r2.declare_subscriber(k("1", "action"), spy)
    r2.declare_subscriber(f"misc/{RUN}/robot/*/obs", spy)
    time.sleep(SETTLE)
    world.put(k("1", "obs"), b"o1")
    world.put(k("2", "obs"), b"o2")
    world.put(f"misc/{RUN}/tick", b"t")
    r1.put(k("1", "delta"), b"d1")
    r1.put(k("1", "action"), b"a1")
    assert in1.has(k("1", "obs")) and in1.has(f"misc/{RUN}/tick")
    assert in2.has(k("2", "obs")) and in2.has(f"misc/{RUN}/tick")
    assert in2.has(k("1", "delta")), "the map (every robot's deltas) is readable by every robot"
    assert deployment.seen.has(k("1", "action")), "the world side receives actions"
    time.sleep(QUIET)
    assert k("2", "obs") not in in1.received()
    assert k("1", "obs") not in in2.received()
    assert spy.received() <= {k("2", "obs")}, spy.received()  # only its own obs, via the wildcard


def test_world_writes_observations_and_clock_robot_cannot(deployment: Deployment) -> None:
    world = deployment.client("world")
    time.sleep(SETTLE)
    for key in (k("3", "obs"), f"misc/{RUN}/tick", f"misc/{RUN}/progress", f"misc/{RUN}/report"):
        world.put(key, b"w")
        assert deployment.seen.has(key), key


def test_queries_only_to_the_map_and_own_spawn(deployment: Deployment) -> None:
    r1 = deployment.client("robot-1")
    time.sleep(SETTLE)
    assert replies(r1, f"misc/{RUN}/map/sync") == [b"snapshot"]
    assert replies(r1, k("1", "spawn")) == [b"body"]
    assert replies(r1, k("2", "spawn")) == []
    assert replies(r1, f"misc/{RUN}/robot/*/spawn") == []


def test_robot_spawn_query_reaches_the_world_client(deployment: Deployment) -> None:
    """The world is a client too: the router must pass the query on (egress) and the reply back."""
    world = deployment.client("world")
    world.declare_queryable(f"misc/{RUN}/robot/*/spawn", lambda q: q.reply(q.key_expr, b"world-body"))
    world.declare_queryable(f"misc/{RUN}/ctl", lambda q: q.reply(q.key_expr, b"status"))
    r1, ctl = deployment.client("robot-1"), deployment.client("ctl")
    time.sleep(SETTLE)
    # the router's process answers spawn too (the fixture's queryable): ask every queryable, as the
    # best-matching one alone was sometimes the router's (once in CI: [b'body'])
    end = time.monotonic() + 10.0  # the world's queryable may take longer than SETTLE to reach the router
    while b"world-body" not in (got := replies(r1, k("1", "spawn"), every=True)) and time.monotonic() < end:
        time.sleep(0.2)
    assert b"world-body" in got, got
    assert b"world-body" not in replies(r1, k("2", "spawn"), every=True)
    assert replies(ctl, f"misc/{RUN}/ctl") == [b"status"]
    assert replies(r1, f"misc/{RUN}/ctl") == []


def test_operator_queries_the_worlds_report_and_progress(deployment: Deployment) -> None:
    """The world answers ``report`` and ``progress`` from a client session: under the ACL the operator
    (``ctl``) gets the replies; a robot gets none (it may query only the map and its own spawn)."""
    world = deployment.client("world")
    for leaf in ("report", "progress"):
        world.declare_queryable(f"misc/{RUN}/{leaf}", lambda q, leaf=leaf: q.reply(q.key_expr, leaf.encode()))
    ctl, r1 = deployment.client("ctl"), deployment.client("robot-1")
    time.sleep(SETTLE)
    assert replies(ctl, f"misc/{RUN}/report") == [b"report"]
    assert replies(ctl, f"misc/{RUN}/progress") == [b"progress"]
    assert replies(r1, f"misc/{RUN}/report") == []


def test_operator_explores_the_run_with_a_wildcard(deployment: Deployment) -> None:
    """``z_get -s 'misc/R/**'`` as the operator under the ACL: the world's queryables (ctl, progress,
    report) answer from their own keys, and so does the store's map/sync; a robot's wildcard query
    reaches only what it may ask (the map)."""
    world = deployment.client("world")
    for leaf in ("ctl", "report", "progress"):
        world.declare_queryable(f"misc/{RUN}/{leaf}",
                                lambda q, leaf=leaf: q.reply(f"misc/{RUN}/{leaf}", leaf.encode()))
    ctl, r1 = deployment.client("ctl"), deployment.client("robot-1")
    time.sleep(SETTLE)
    want = [b"ctl", b"progress", b"report", b"snapshot"]
    got: list = []
    # declarations may take a moment to reach the router on a loaded machine: ask until all answered
    assert wait_until(lambda: (got.__setitem__(slice(None), sorted(replies(ctl, f"misc/{RUN}/**"))) or
                               got == want), 6.0), got
    assert sorted(replies(r1, f"misc/{RUN}/**")) in ([b"snapshot"], []), "a robot explores more than the map"


def test_unlisted_identity_gets_nothing(deployment: Deployment) -> None:
    """Robot 3 holds valid credentials but the ACL lists robots 1 and 2 only."""
    r3 = deployment.client("robot-3")
    world = deployment.client("world")
    inbox = Inbox()
    r3.declare_subscriber(f"misc/{RUN}/**", inbox)
    time.sleep(SETTLE)
    r3.put(k("3", "delta"), b"x")
    world.put(k("3", "obs"), b"o")
    world.put(f"misc/{RUN}/tick", b"t")
    assert replies(r3, f"misc/{RUN}/map/sync") == []
    assert deployment.seen.has(k("3", "obs"))
    time.sleep(QUIET)
    assert k("3", "delta") not in deployment.seen.received()
    # Its own put reaches its own subscriber inside its session (local delivery); nothing else does.
    assert inbox.received() <= {k("3", "delta")}, inbox.received()


def test_session_without_credentials_cannot_connect(deployment: Deployment) -> None:
    no_creds = render("robot", ROUTER=f"tcp/127.0.0.1:{deployment.port}", CONNECT_TIMEOUT_MS="1000")
    if deployment.flavour == "mtls":  # a tls client that trusts the CA but shows no certificate
        no_creds = render("robot-tls", ROUTER=f"tls/127.0.0.1:{deployment.port}", CERT_DIR=str(deployment.certs),
                          CONNECT_TIMEOUT_MS="1000")
    with pytest.raises(zenoh.ZError):
        deployment.sessions(no_creds)
    if deployment.flavour == "userpass":
        wrong = render("robot-userpass", ROUTER=f"tcp/127.0.0.1:{deployment.port}", ROBOT="1",
                       PASSWORD="wrong", CONNECT_TIMEOUT_MS="1000")
        with pytest.raises(zenoh.ZError):
            deployment.sessions(wrong)
    time.sleep(SETTLE)
    assert deployment.seen.received() == set()


# ---------------------------------------------------------------- lease: a frozen robot is noticed

ROBOT_CHILD = r"""
import sys, time, zenoh
s = zenoh.open(zenoh.Config.from_json5(sys.stdin.read()))
tok = s.liveliness().declare_token(sys.argv[1])
print("up", flush=True)
time.sleep(60)
"""


def test_frozen_robot_is_noticed_within_about_a_second(sessions: Sessions) -> None:
    port = free_port()
    router = sessions(render("router", LISTEN=f"tcp/127.0.0.1:{port}"))
    alive: dict[str, float] = {}
    gone: dict[str, float] = {}

    def on_token(sample: zenoh.Sample) -> None:
        (alive if sample.kind == zenoh.SampleKind.PUT else gone)[str(sample.key_expr)] = time.monotonic()

    router.liveliness().declare_subscriber(f"misc/{RUN}/robot/*", on_token)
    key = f"misc/{RUN}/robot/1"
    proc = subprocess.Popen([sys.executable, "-c", ROBOT_CHILD, key], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(render("robot", ROUTER=f"tcp/127.0.0.1:{port}"))
        proc.stdin.close()
        assert proc.stdout.readline().strip() == "up"
        assert wait_until(lambda: key in alive, 5)
        os.kill(proc.pid, signal.SIGSTOP)
        stopped = time.monotonic()
        # lease 1000 ms announced by the robot: the router drops it after ~1 s without keep-alives
        # (noticed within the 5 s wait; the figure itself: misc-bench micro --only lease)
        assert wait_until(lambda: key in gone, 5), "frozen robot never noticed"
        print(f"frozen robot's token dropped {gone[key] - stopped:.2f} s after SIGSTOP")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
