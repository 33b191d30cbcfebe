"""The Zenoh bus on loopback: a run-time port, cross-process delivery, validation, no exposure."""

import os
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
import zenoh

from supervisor.run import router as router_cmd
from uuvsim import bus, codec, topics


def _sockets(pid: int) -> list[tuple[str, str, int, str]]:
    """(proto, local ip, port, state) of every TCP/UDP socket that process ``pid`` holds."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/{pid}/net/{proto}") as f:
            next(f)
            for line in f:
                cols = line.split()
                if cols[9] not in inodes:
                    continue
                addr, port = cols[1].split(":")
                raw = bytes.fromhex(addr)
                if len(raw) == 4:
                    ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
                else:
                    words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]
                    ip = socket.inet_ntop(socket.AF_INET6, b"".join(words))
                found.append((proto, ip, int(port, 16), cols[3]))
    return found


@pytest.fixture
def router():
    session, endpoint = bus.open_router()
    try:
        yield endpoint
    finally:
        session.close()


def test_router_port_is_chosen_at_run_time(router):
    assert router.startswith("tcp/127.0.0.1:")
    port = int(router.rsplit(":", 1)[1])
    assert port not in (0, 7447)
    second, endpoint2 = bus.open_router()
    try:
        assert endpoint2 != router
    finally:
        second.close()


PUBLISHER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from uuvsim import bus, codec, topics
    endpoint, run, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    with bus.Bus(endpoint, run, "ocean", 0) as b:
        time.sleep(1.0)                      # let the subscription reach the router
        for k in range(n):
            b.publish(topics.STATE, 1, k, codec.State(eta=np.full(5, k), nu=np.zeros(5)))
        b.publish(topics.STATE, 2, 0, codec.State(eta=np.zeros(5), nu=np.zeros(5)))
        time.sleep(0.5)
""")


def test_two_processes_exchange_messages(router):
    got, lock = [], threading.Lock()
    with bus.Bus(router, "bus-test", "supervisor", 0) as b:
        def on_state(m, i):
            with lock:
                got.append((i, m.step, m.body.eta[0]))
        b.subscribe(topics.STATE, on_state)
        child = subprocess.run([sys.executable, "-c", PUBLISHER, router, "bus-test", "200"],
                               timeout=60, capture_output=True, text=True)
        assert child.returncode == 0, child.stderr
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(got) < 201:
            time.sleep(0.05)
    assert [(i, k, e) for i, k, e in got if i == 1] == [(1, k, float(k)) for k in range(200)]
    assert (2, 0, 0.0) in got


def test_other_runs_are_not_heard(router):
    got = []
    state = codec.State(eta=np.zeros(5), nu=np.zeros(5))
    with (bus.Bus(router, "run-a", "supervisor", 0) as a,
          bus.Bus(router, "run-b", "ocean", 0) as b,
          bus.Bus(router, "run-a", "ocean", 0) as same_run):
        a.subscribe(topics.STATE, lambda m, i: got.append(m.step))
        time.sleep(0.5)
        b.publish(topics.STATE, 1, 7, state)            # another run: never heard
        # the positive control, sent after it: the subscription works, and on one router the
        # two messages would arrive in order
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not got:
            same_run.publish(topics.STATE, 1, 8, state)
            time.sleep(0.2)
    assert got and set(got) == {8}


def test_spoofed_and_malformed_messages_are_counted_and_dropped(router):
    got = []
    with bus.Bus(router, "spoof", "channel", 0) as rx, bus.Bus(router, "spoof", "ocean", 0) as tx:
        rx.subscribe(topics.COMMAND, lambda m, i: got.append((i, m.id)))
        time.sleep(0.5)
        good = codec.encode("vehicle", 3, 0, codec.Command(tau=np.zeros(5)))
        spoofed = codec.encode("vehicle", 4, 0, codec.Command(tau=np.zeros(5)))
        wrong_role = codec.encode("ocean", 3, 0, codec.Command(tau=np.zeros(5)))
        key = tx.keys.key(topics.COMMAND, 3)
        for payload in (good, spoofed, wrong_role, b"garbage"):
            tx.session.put(key, payload)
        tx.session.put(tx.keys.base + "/cmd/x", good)
        time.sleep(0.5)
    assert got == [(3, 3)]
    assert rx.rejected == 4
    assert rx.rejected_by["spoofed"] == 2 and rx.rejected_by["malformed"] == 2


def test_a_leaders_key_carries_only_the_leader():
    """The role is the key's (the router authenticated it), never the envelope's alone."""
    packet = codec.Tx(packet=None)
    ok = codec.decode(codec.encode("leader", 0, 3, packet))
    topics.check(topics.TX, 0, ok)
    for role, ident, key_id in (("vehicle", 0, 0), ("leader", 2, 2)):
        with pytest.raises(codec.CodecError, match="spoofed"):
            topics.check(topics.TX, key_id, codec.decode(codec.encode(role, ident, 3, packet)))


def _message(step: int, tau: float = 0.0) -> codec.Message:
    return codec.decode(codec.encode("vehicle", 1, step, codec.Command(tau=np.full(5, tau))))


def test_the_mailbox_takes_the_first_valid_message_of_a_sender_and_step():
    box = bus.Mailbox()
    assert box.offer(topics.COMMAND, 1, _message(4)) is None
    assert box.offer(topics.COMMAND, 1, _message(4)) == "duplicate"
    assert box.offer(topics.COMMAND, 1, _message(4, 9.0)) == "conflicting"
    assert box.offer(topics.COMMAND, 2, _message(4, 9.0)) is None     # another sender
    assert box.take(topics.COMMAND, 1, 4).tau[0] == 0.0                 # the first one
    # taken, and still not replaced until the step is discarded
    assert box.offer(topics.COMMAND, 1, _message(4, 9.0)) == "conflicting"
    box.discard_before(5)
    assert box.offer(topics.COMMAND, 1, _message(4)) == "stale"
    assert not box.has(topics.COMMAND, 1, 4)
    box.accept_late(topics.COMMAND)        # real time takes a late one in the next step
    assert box.offer(topics.COMMAND, 1, _message(4)) is None
    assert box.offer(topics.COMMAND, 1, _message(4)) == "duplicate"


def test_nothing_listens_beyond_loopback(router):
    with bus.Bus(router, "exposure", "ocean", 0):
        time.sleep(0.3)
        socks = _sockets(os.getpid())
    listening = [s for s in socks if s[0].startswith("tcp") and s[3] == "0A"]
    assert listening, "the router should listen somewhere"
    assert all(ip == "127.0.0.1" for _, ip, _, _ in listening), listening
    # No scouting: no UDP socket at all (multicast scouting would bind 0.0.0.0:7446).
    assert [s for s in socks if s[0].startswith("udp")] == []


def test_liveness_counts_a_replayed_token_once_and_waits_for_a_reset_session():
    from uuvsim import node

    live = node.Liveness(bus.Mailbox())
    live.on_change("ocean", 0, "a", True)
    live.on_change("ocean", 0, "a", True)  # a session reset replays the token
    live.on_change("ocean", 0, "a", False)
    assert not live.alive("ocean", 0)
    assert live.recently_died("ocean", 0)
    # The token leaves and comes back (our own session was reset): not gone.
    threading.Timer(0.1, live.on_change, ("ocean", 0, "a", True)).start()
    assert live.gone([("ocean", 0)], grace_s=2.0) == []
    # A new incarnation replaces an old one without a gap.
    live.on_change("channel", 0, "b", True)
    live.on_change("channel", 0, "c", True)
    live.on_change("channel", 0, "b", False)
    assert live.alive("channel", 0)
    # One that never comes back is gone once the grace has passed.
    live.on_change("ocean", 0, "a", False)
    started = time.monotonic()
    assert live.gone([("ocean", 0), ("channel", 0)], grace_s=0.2) == [("ocean", 0)]
    assert time.monotonic() - started >= 0.2


def _certificates(folder, san: str) -> bus.Tls:
    """A test CA and a node certificate for ``san`` (e.g. ``IP:127.0.0.1``), by openssl."""
    folder.mkdir(exist_ok=True)

    def openssl(*args):
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)
    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj",
            "/CN=uuvf-test-ca", "-keyout", "ca.key", "-out", "ca.pem")
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=uuvf-node", "-keyout",
            "node.key", "-out", "node.csr")
    (folder / "ext.cnf").write_text(f"subjectAltName={san}\n")
    openssl("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-days", "2", "-extfile", "ext.cnf", "-out", "node.pem")
    return bus.Tls(folder / "node.pem", folder / "node.key", folder / "ca.pem")


def test_tls_checks_the_host_name(tmp_path):
    """Issue 21: TLS skipped the host-name check, so any certificate of the CA would do for
    any host. A client now connects only to a router whose certificate names the host it
    dials (here 127.0.0.1)."""
    right = _certificates(tmp_path / "right", "IP:127.0.0.1")
    wrong = _certificates(tmp_path / "wrong", "DNS:elsewhere.example")
    for tls, ok in ((right, True), (wrong, False)):
        router, endpoint = bus.open_router("tls/127.0.0.1:0", tls=tls)
        try:
            c = bus.config("client", connect=[endpoint], tls=tls)
            c.insert_json5("connect/timeout_ms", "3000")
            if ok:
                zenoh.open(c).close()
            else:
                with pytest.raises(zenoh.ZError):
                    zenoh.open(c)
        finally:
            router.close()


def test_a_plain_listener_beyond_loopback_needs_allow_plain(tmp_path):
    assert router_cmd.plain_beyond_loopback("tcp/10.0.0.1:7447")
    assert not router_cmd.plain_beyond_loopback("tcp/127.0.0.1:7447")
    assert not router_cmd.plain_beyond_loopback("tls/10.0.0.1:7447")
    done = subprocess.run([sys.executable, "-m", "supervisor", "router", "--listen",
                           "tcp/10.0.0.1:7447", "--credentials", str(tmp_path / "c")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--allow-plain" in done.stderr
    assert not (tmp_path / "c").exists()       # refused before anything was written


def test_an_oversize_message_is_dropped_at_the_router_and_stalls_nobody(router):
    """Zenoh fragments a message above about 48 KB, and a fragmented one sent with BLOCK
    stalled the receiving client's link (the message after it never came; the router closed
    the link 5 s later). The run's router drops one bigger than the codec's limit at its door:
    the next message arrives, and honest senders cannot make one (encode refuses)."""
    got = []
    with bus.Bus(router, "big", "vehicle", 1) as rx, bus.Bus(router, "big", "ocean", 0) as tx:
        rx.session.declare_subscriber(rx.keys.key(topics.STATE, 1),
                                      lambda s: got.append(len(s.payload.to_bytes())))
        time.sleep(0.5)
        key = tx.keys.key(topics.STATE, 1)
        for payload in (b"\x00" * (4 * codec.MAX_MESSAGE_BYTES), b"after"):
            tx.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not got:
            time.sleep(0.05)
    assert got == [len(b"after")]
    with pytest.raises(ValueError, match="exceeds the limit"):
        codec.encode("channel", 1, 0, codec.Inbox(packets=tuple(
            codec.Packet(0, 0, 1, np.zeros((16, 5)), np.zeros((15, 5))) for _ in range(40))))
