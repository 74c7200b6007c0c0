"""Zenoh session configuration: explicit endpoints, no multicast scouting, short lease, files."""

from __future__ import annotations

import argparse
import queue

import pytest
from conftest import free_port

from misc_mapstore.zenoh_cfg import LEASE_KEY, add_zenoh_args, config_from_args, open_session, session_config


def test_config_keys(tmp_path):
    c = session_config("router", ["tcp/127.0.0.1:7448"], lease_ms=1000, extra_json5={"transport/link/tx/keep_alive": 5})
    assert c.get_json("mode") == '"router"'
    assert c.get_json("listen/endpoints") == '["tcp/127.0.0.1:7448"]'
    assert c.get_json("scouting/multicast/enabled") == "false"
    assert c.get_json("scouting/gossip/enabled") == "false"
    assert c.get_json(LEASE_KEY) == "1000"
    assert c.get_json("transport/link/tx/keep_alive") == "5"
    assert session_config("peer").get_json("listen/endpoints") == "[]"  # never zenoh's all-interfaces default
    assert session_config("peer", gossip=True).get_json("scouting/gossip/enabled") == "true"
    f = tmp_path / "z.json5"
    f.write_text('{ // a deploy config\n listen: { endpoints: ["tcp/127.0.0.1:0"] },\n'
                 ' scouting: { multicast: { enabled: true } } }')
    c = session_config("client", connect=["tcp/127.0.0.1:7448"], config_file=str(f))
    assert c.get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'  # the file's endpoints survive
    assert c.get_json("scouting/multicast/enabled") == "false"  # but multicast is always off
    assert c.get_json("connect/endpoints") == '["tcp/127.0.0.1:7448"]'
    with pytest.raises(ValueError):
        session_config("bogus")
    with pytest.raises(ValueError):
        session_config(config_file=str(tmp_path / "missing.json5"))
    with pytest.raises(ValueError):
        session_config(extra_json5="[1, 2]")


def test_args():
    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    a = p.parse_args(["--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2", "--mode", "client"])
    c = config_from_args(a, "peer", lease_ms=900)
    assert c.get_json("connect/endpoints") == '["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]'.replace(", ", ",")
    assert c.get_json("mode") == '"client"' and c.get_json(LEASE_KEY) == "900"
    c = config_from_args(p.parse_args([]), "router", default_listen=["tcp/127.0.0.1:7447"])
    assert c.get_json("mode") == '"router"' and c.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'


def test_two_sessions_talk():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session("router", [ep])
    try:
        peer = open_session("client", connect=[ep], lease_ms=1000)
        try:
            got: queue.Queue = queue.Queue()
            sub = router.declare_subscriber("t/**", lambda s: got.put(bytes(s.payload)))
            for _ in range(50):
                peer.put("t/x", b"hello")
                try:
                    assert got.get(timeout=0.1) == b"hello"
                    break
                except queue.Empty:
                    continue
            else:
                raise AssertionError("no message arrived")
            sub.undeclare()
        finally:
            peer.close()
    finally:
        router.close()


def test_endpoints_on_the_command_line_and_in_the_file_must_agree(tmp_path):
    """``--listen``/``--connect`` and a config file's endpoints: the same ones are accepted, different
    ones are refused with one line naming both (no silent override); given in one place, that one wins,
    and a default listen endpoint never replaces the file's."""
    f = tmp_path / "router.json5"
    f.write_text('{ mode: "router", listen: { endpoints: ["tls/0.0.0.0:7447"] },'
                 ' connect: { endpoints: ["tcp/127.0.0.1:7000"] } }')
    same = session_config("router", listen=["tls/0.0.0.0:7447"], connect=["tcp/127.0.0.1:7000"],
                          config_file=str(f))
    assert same.get_json("listen/endpoints") == '["tls/0.0.0.0:7447"]'
    with pytest.raises(ValueError, match=r"--listen tls/0.0.0.0:7448 conflicts with listen/endpoints"):
        session_config("router", listen=["tls/0.0.0.0:7448"], config_file=str(f))
    with pytest.raises(ValueError, match=r"--connect tcp/127.0.0.1:7001 conflicts"):
        session_config("router", connect=["tcp/127.0.0.1:7001"], config_file=str(f))
    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    c = config_from_args(p.parse_args(["--zenoh-config", str(f)]), "router", default_listen=["tcp/127.0.0.1:1"])
    assert c.get_json("listen/endpoints") == '["tls/0.0.0.0:7447"]'  # the file's, not the default
    bare = tmp_path / "bare.json5"
    bare.write_text("{ }")
    c = session_config("client", listen=["tcp/127.0.0.1:9"], connect=["tcp/127.0.0.1:8"], config_file=str(bare))
    assert c.get_json("listen/endpoints") == '["tcp/127.0.0.1:9"]'
    assert c.get_json("connect/endpoints") == '["tcp/127.0.0.1:8"]'


def test_mapstore_refuses_a_listen_conflicting_with_its_config_file(tmp_path):
    import subprocess
    import sys

    f = tmp_path / "router.json5"
    f.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    p = subprocess.run([sys.executable, "-m", "misc_world.launch.mapstore", "--mode", "router", "--listen",
                        f"tcp/127.0.0.1:{free_port()}", "--zenoh-config", str(f), "--run", "c", "--map", "tee1"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "conflicts with listen/endpoints" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_zenoh_reason_drops_the_rust_source_location():
    from misc_mapstore.zenoh_cfg import zenoh_reason

    e = RuntimeError("Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at "
                     "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:447.")
    assert zenoh_reason(e) == "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!"
    assert zenoh_reason(RuntimeError("plain")) == "plain"
    assert zenoh_reason(RuntimeError("")) == "RuntimeError"


def test_default_connect_only_when_no_endpoint_is_given():
    # before: misc-world run / misc-agent with no --connect opened a peer session with no endpoint and,
    # scouting off, waited for ever for robots / a world nobody could reach (misc-ctl alone defaulted)
    from misc_mapstore.zenoh_cfg import DEFAULT_ROUTER, default_connect

    def ns(**kw):
        base = {"connect": [], "listen": [], "zenoh_config": None}
        return argparse.Namespace(**{**base, **kw})

    a = ns()
    default_connect(a)
    assert a.connect == [DEFAULT_ROUTER] == ["tcp/127.0.0.1:7447"]
    for given in ({"connect": ["tcp/127.0.0.1:9"]}, {"listen": ["tcp/127.0.0.1:9"]}, {"zenoh_config": "r.json5"}):
        a = ns(**given)
        default_connect(a)
        assert a.connect == given.get("connect", []), given


def test_a_listen_port_in_use_fails_at_once():
    # before: misc-world run / misc-agent --listen on a port another process holds said "no router at
    # (peers) yet; trying for up to 20 s", retried a bind that could not succeed for the whole
    # --connect-timeout / --spawn-timeout, then gave up with status 1 / 3
    import socket

    from misc_mapstore.zenoh_cfg import ListenError, open_retry

    port = free_port()
    waited = []
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        with pytest.raises(ListenError, match="Address already in use"):
            open_retry(session_config("peer", listen=[f"tcp/127.0.0.1:{port}"]), 120.0,
                       waiting=lambda: waited.append(1))
    assert waited == []
