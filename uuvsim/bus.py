"""The Zenoh bus: loopback sessions, validated subscriptions, liveliness, and lockstep waiting.

- Sessions never scout by multicast or gossip and never listen on all interfaces: the router
  listens on ``tcp/127.0.0.1:0`` and the kernel-chosen port is read back from the admin space, so
  parallel runs never collide; every other process is a client of that router (a router hub with
  client leaves is the topology that delivers leaf to leaf).
- A router opened with a credentials folder (:mod:`uuvsim.access`) admits only clients that log
  in with a user and password of its dictionary, and applies the run's access control list; a
  client logs in with the user and password of its credentials file.
- ``tls/`` endpoints use mutual TLS with the certificate, key and CA of :class:`Tls`.
- Publishers use BLOCK congestion control: with the default DROP, loopback loses messages under
  load, and lockstep would then wait for them until the deadline.
- A process holding a callback subscriber never exits unless its session is closed, so
  :class:`Bus` is a context manager that always closes it.
- Every received message is decoded and checked against its stream (:func:`topics.check`); a bad
  one is counted by cause (:data:`codec.REJECT_CAUSES`) in :attr:`Bus.rejected_by`, logged once
  per stream and cause, and dropped. A handler may reject too, by returning the cause.
- A lockstep :class:`Mailbox` takes the first valid message of each sender and step
  (:meth:`Mailbox.offer`): a later copy is a ``duplicate`` or ``conflicting``, one of a step
  the process is done with ``stale``.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from uuvsim import access, codec, topics

LOOPBACK_LISTEN = "tcp/127.0.0.1:0"
#: Shortest liveliness lease (ms): a hung (SIGSTOPped) process loses its session after about
#: this long. Lockstep runs use twice their deadline (uuvsim.node.connect, and the router: it
#: is the router's lease that ends a hung client's session, measured), so that a hang is judged
#: by the deadline, never by the lease.
LEASE_MS = 1000
#: How long a client keeps trying to reach the router at start-up (ms).
CONNECT_TIMEOUT_MS = 10000
#: How long a closing session waits for its last messages to leave (s).
FLUSH_S = 0.2
#: Longest sleep of a lockstep wait between two looks at its condition (s).
POLL_S = 0.05
#: A router drops a message bigger than this (bytes: the codec's limit and room for Zenoh's
#: own headers) that reaches it in fragments, before they could stall a receiver's link
#: (uuvsim.codec.MAX_MESSAGE_BYTES); a smaller one travels whole, and its receiver's codec
#: rejects it if it is above the codec's limit.
ROUTER_MAX_MESSAGE_BYTES = codec.MAX_MESSAGE_BYTES + 2048
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Tls:
    """PEM files for mutual TLS on ``tls/`` endpoints: this side's certificate and key, and the
    CA that signed the other side's."""

    certificate: Path
    key: Path
    ca: Path

    def check(self) -> None:
        for name in ("certificate", "key", "ca"):
            path = Path(getattr(self, name))
            if not path.is_file():
                raise ValueError(f"TLS {name} {path}: no such file")


def config(mode: str, listen=(), connect=(), admin: bool = False,
           login: tuple[str, str] | None = None, dictionary: Path | None = None,
           acl: dict | None = None, tls: Tls | None = None,
           lease_ms: int = LEASE_MS, zid: str | None = None) -> zenoh.Config:
    """A Zenoh config for ``mode`` with explicit endpoints and no scouting; ``login`` (user,
    password) to log in to a router, ``dictionary`` and ``acl`` for a router that checks who
    comes in and what they say; ``zid`` the session's id (None: Zenoh draws one)."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    if zid is not None:
        c.insert_json5("id", json.dumps(zid))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("transport/link/tx/lease", str(lease_ms))
    if mode == "client":
        c.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    if admin:
        c.insert_json5("adminspace/enabled", "true")
    if mode == "router":
        c.insert_json5("transport/link/rx/max_message_size", str(ROUTER_MAX_MESSAGE_BYTES))
    usrpwd = {}
    if login is not None:
        usrpwd.update(user=login[0], password=login[1])
    if dictionary is not None:
        usrpwd["dictionary_file"] = str(dictionary)
    if usrpwd:
        c.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    if acl is not None:
        c.insert_json5("access_control", json.dumps(acl))
    if tls is not None:
        tls.check()
        c.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": str(tls.ca), "enable_mtls": True,
            "listen_private_key": str(tls.key), "listen_certificate": str(tls.certificate),
            "connect_private_key": str(tls.key), "connect_certificate": str(tls.certificate),
            # the other side's certificate must name the host connected to (subjectAltName)
            "verify_name_on_connect": True}))
    return c


def open_router(listen: str = LOOPBACK_LISTEN, credentials: Path | None = None,
                acl: dict | None = None, connect=(), tls: Tls | None = None,
                lease_ms: int = LEASE_MS) -> tuple[zenoh.Session, str]:
    """Opens a router session on ``listen`` and returns it with the endpoint clients should use.

    With a ``credentials`` folder (:func:`uuvsim.access.write`) the router admits only the users
    of its dictionary and applies ``acl``; it logs in to the routers of ``connect`` (another
    host's) as :data:`uuvsim.access.ROUTER`.
    """
    login = dictionary = None
    if credentials is not None:
        if connect:
            login = access.read(Path(credentials) / f"{access.ROUTER}.json")
        dictionary = Path(credentials) / access.DICTIONARY
    session = zenoh.open(config("router", [listen], connect, admin=True, login=login,
                                dictionary=dictionary, acl=acl, tls=tls, lease_ms=lease_ms))
    try:
        locators: list[str] = []
        for reply in session.get(f"@/{session.zid()}/router", timeout=5.0):
            if reply.ok is not None:
                locators = json.loads(reply.ok.payload.to_string()).get("locators", [])
        host = listen.rsplit(":", 1)[0]
        chosen = [loc for loc in locators if loc.startswith(host + ":")]
        if host.split("/")[-1] in ("0.0.0.0", "[::]"):   # every interface: any will do
            chosen = sorted(locators, key=lambda loc: "127.0.0.1" not in loc)
        if not chosen:
            raise RuntimeError(f"router did not report a locator on {host}: {locators}")
        return session, chosen[0]
    except BaseException:
        session.close()
        raise


def router_sessions(router: zenoh.Session) -> set[str]:
    """The Zenoh ids of the sessions connected to ``router`` (its admin space)."""
    peers: set[str] = set()
    for reply in router.get(f"@/{router.zid()}/router", timeout=2.0):
        if reply.ok is not None:
            data = json.loads(reply.ok.payload.to_string())
            peers |= {s["peer"] for s in data.get("sessions", []) if "peer" in s}
    return peers


class Bus:
    """One process's session on the run's bus, with its role and id."""

    def __init__(self, connect: str, run: str, role: str, ident: int,
                 credentials: Path | tuple[str, str] | None = None, tls: Tls | None = None,
                 lease_ms: int = LEASE_MS, zid: str | None = None):
        """A client session on the router at ``connect``, logged in with ``credentials``: a
        (user, password), or a credentials file (None: without; only a router without
        authentication lets it in); ``zid``: the id to open the session with. A ``cli``
        login's session opens with an id that proves it (uuvsim.access.cli_zid)."""
        if role not in codec.ROLES:
            raise ValueError(f"unknown role {role!r}")
        self.keys = topics.Keys(run)
        self.role, self.ident = role, ident
        login = (access.read(credentials) if isinstance(credentials, str | Path)
                 else credentials)
        if zid is None and login is not None and login[0] == access.CLI:
            zid = access.cli_zid(login[1])
        self.session = zenoh.open(config("client", connect=[connect], login=login, tls=tls,
                                         lease_ms=lease_ms, zid=zid))
        #: Rejected messages by cause (every cause of codec.REJECT_CAUSES, 0 until one comes).
        self.rejected_by: dict[str, int] = dict.fromkeys(codec.REJECT_CAUSES, 0)
        self._reasons: set[tuple[str, str]] = set()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._keep: list = []  # subscribers, tokens and queryables live as long as the bus
        self._lock = threading.Lock()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        # zenoh-python has no flush: give the last puts (by a publisher or by session.put)
        # time to leave before the session goes; a process's final messages, e.g. the ocean's
        # last step, were otherwise lost.
        time.sleep(FLUSH_S)
        self._keep.clear()
        self._publishers.clear()
        self.session.close()

    # --- publishing --------------------------------------------------------------------------

    def publish(self, stream: topics.Stream, ident: int | None, step: int, body) -> None:
        """Publishes ``body`` on ``stream`` (for vehicle ``ident``), stamped with ``step``."""
        sender = (self.role, self.ident) if stream.by_sender else None
        key = self.keys.key(stream, ident, sender)
        with self._lock:  # callbacks publish too
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE)
                self._publishers[key] = pub
        envelope_id = self.ident if ident is None else ident
        pub.put(codec.encode(self.role, envelope_id, step, body))

    # --- receiving ---------------------------------------------------------------------------

    @property
    def rejected(self) -> int:
        """How many received messages were rejected, whatever the cause."""
        return sum(self.rejected_by.values())

    def reject(self, cause: str, where: str, detail: str, count: int = 1) -> None:
        """Counts ``count`` bad messages of ``cause`` (one of codec.REJECT_CAUSES) received on
        ``where`` (a stream's name); logs each (where, cause) once."""
        if cause not in self.rejected_by:
            raise ValueError(f"unknown reject cause {cause!r}")
        with self._lock:
            self.rejected_by[cause] += count
            first = (where, cause) not in self._reasons
            self._reasons.add((where, cause))
        if first:
            log.warning("rejected a message on %s (%s): %s; further ones are only counted",
                        where, cause, detail)

    def subscribe(self, stream: topics.Stream,
                  handler: Callable[[codec.Message, int | None], str | None],
                  ident: int | None = None,
                  steps: Callable[[int], bool] | None = None) -> None:
        """Calls ``handler(message, key_id)`` for every valid message on ``stream``; a handler
        that returns a cause of codec.REJECT_CAUSES (e.g. :meth:`Mailbox.offer`'s) has
        rejected the message, and it is counted.

        ``ident`` None subscribes to every id of a per-vehicle stream. ``steps``: whether a
        message stamped with that step can be legitimate (uuvsim.node.StepWindow); one stamped
        beyond is rejected as ``early``. Runs on Zenoh's thread.
        """
        expr = self.keys.key(stream, ident) if ident is not None else self.keys.all(stream)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                got, key_id = self.keys.parse(str(sample.key_expr))
                if got is not stream:
                    raise codec.CodecError(f"key {sample.key_expr} is not a {stream.name} key")
                message = codec.decode(sample.payload.to_bytes(), expect=stream.kind)
                topics.check(stream, key_id, message)
                if stream.by_sender and self.keys.sender(str(sample.key_expr)) != (
                        message.role, message.id):
                    raise codec.SpoofedError(f"{stream.name}: sender {message.role} "
                                             f"{message.id} does not match the key (spoofed)")
            except (codec.CodecError, ValueError) as err:
                self.reject("spoofed" if isinstance(err, codec.SpoofedError) else "malformed",
                            stream.name, str(err))
                return
            if steps is not None and not steps(message.step):
                self.reject("early", stream.name, f"step {message.step} beyond the window "
                            f"(from {message.role} {message.id})")
                return
            try:
                cause = handler(message, key_id)
            except Exception:  # a handler bug must not vanish into Zenoh's thread
                log.exception("handler for %s failed", stream.name)
                return
            if cause is not None:
                self.reject(cause, stream.name, f"step {message.step} from {message.role} "
                            f"{message.id}")

        self._keep.append(self.session.declare_subscriber(expr, on_sample))

    # --- liveliness --------------------------------------------------------------------------

    def declare_alive(self) -> None:
        """Declares this process's liveliness token (with a per-incarnation suffix)."""
        incarnation = f"{os.getpid()}-{time.monotonic_ns()}"
        key = self.keys.alive(self.role, self.ident, incarnation)
        self._keep.append(self.session.liveliness().declare_token(key))

    def watch_alive(self, on_change: Callable[[str, int, str, bool], None]) -> None:
        """Calls ``on_change(role, id, incarnation, alive)`` for every token that comes or goes."""
        prefix = self.keys.alive("", "", "").rstrip("/")

        def on_sample(sample: zenoh.Sample) -> None:
            parts = str(sample.key_expr)[len(prefix):].strip("/").split("/")
            if len(parts) != 3 or not parts[1].lstrip("-").isdigit():
                return
            on_change(parts[0], int(parts[1]), parts[2], sample.kind == zenoh.SampleKind.PUT)

        self._keep.append(self.session.liveliness().declare_subscriber(
            self.keys.alive(), on_sample, history=True))

    def queryable(self, name: str, answer: Callable[..., bytes], by_id: bool = False) -> None:
        """Answers queries on ``name`` with ``answer(parameters)`` (inside the callback). With
        ``by_id``, queries on ``name/<id>`` with ``answer(parameters, id)``: the id is taken
        from the key, on which the router lets only that id's login ask (uuvsim.access), never
        from what the asker writes in its parameters."""

        def on_query(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            try:
                if by_id:
                    payload = answer(str(query.parameters), int(key.rsplit("/", 1)[1]))
                else:
                    payload = answer(str(query.parameters))
            except Exception as err:  # an answer must always come back
                log.exception("query %s failed", name)
                payload = json.dumps({"error": str(err)}).encode()
            query.reply(key if by_id else self.keys.query(name), payload)

        key = f"{self.keys.query(name)}/*" if by_id else self.keys.query(name)
        self._keep.append(self.session.declare_queryable(key, on_query))

    def ask(self, name: str, parameters: str = "", timeout_s: float = 5.0) -> bytes | None:
        """Sends one query to ``name`` and returns the first reply's payload, or None."""
        for reply in self.session.get(f"{self.keys.query(name)}?{parameters}",
                                      timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        return None


class Mailbox:
    """Messages of a lockstep process, by (stream, id, step), with a wait that has a deadline.

    Zenoh callbacks :meth:`put` into it; the main thread :meth:`wait` s on a condition that also
    wakes on liveliness changes (:meth:`notify`).
    """

    def __init__(self):
        self.cond = threading.Condition()
        self._items: dict[tuple[str, int | None, int], object] = {}
        #: (stream, id, step) -> the digest of the message taken there, kept until the step is
        #: discarded, so that a copy arriving after the take is still recognised.
        self._taken: dict[tuple[str, int | None, int], bytes] = {}
        #: Messages stamped before this step are ``stale`` (:meth:`discard_before`), but on the
        #: streams in ``_late_ok``.
        self._floor = 0
        self._late_ok: set[str] = set()

    def put(self, stream: topics.Stream, ident: int | None, step: int, body) -> None:
        """Files ``body`` (a fact of this process's own, e.g. a clock tick it heard: a later
        put replaces it); what comes from a sender goes through :meth:`offer`."""
        with self.cond:
            self._items[(stream.name, ident, step)] = body
            self.cond.notify_all()

    def offer(self, stream: topics.Stream, ident: int | None, message: codec.Message,
              body=None) -> str | None:
        """Files ``message``'s body (or ``body``, what the receiver makes of it) under
        (stream, ident, its step) unless one is there already: the first valid message of a
        sender and step wins. Returns None if it was taken, else the cause of its rejection:
        ``duplicate`` (an exact copy), ``conflicting`` (a different message for a step already
        taken) or ``stale`` (a step this process is done with)."""
        key = (stream.name, ident, message.step)
        with self.cond:
            if message.step < self._floor and stream.name not in self._late_ok:
                return "stale"
            taken = self._taken.get(key)
            if taken is not None:
                return "duplicate" if taken == message.digest else "conflicting"
            self._taken[key] = message.digest
            self._items[key] = message.body if body is None else body
            self.cond.notify_all()
        return None

    def accept_late(self, stream: topics.Stream) -> None:
        """Lets messages of ``stream`` stamped before the floor in (a real-time process takes a
        late one in the next step); they are still taken once per sender and step."""
        with self.cond:
            self._late_ok.add(stream.name)

    def notify(self) -> None:
        with self.cond:
            self.cond.notify_all()

    def has(self, stream: topics.Stream, ident: int | None, step: int) -> bool:
        return (stream.name, ident, step) in self._items

    def take(self, stream: topics.Stream, ident: int | None, step: int):
        with self.cond:
            return self._items.pop((stream.name, ident, step), None)

    def newest(self, stream: topics.Stream, ident: int | None) -> int | None:
        """The latest step held for (stream, ident), or None."""
        with self.cond:
            steps = [s for (name, i, s) in self._items if name == stream.name and i == ident]
        return max(steps, default=None)

    def take_upto(self, stream: topics.Stream, ident: int | None, step: int) -> list:
        """Takes every message of (stream, ident) stamped at or before ``step``, in step order."""
        with self.cond:
            keys = sorted(k for k in self._items
                          if k[0] == stream.name and k[1] == ident and k[2] <= step)
            return [self._items.pop(k) for k in keys]

    def discard_before(self, step: int) -> None:
        """Forgets everything stamped before ``step``; a message stamped before it that comes
        later is ``stale`` (:meth:`offer`)."""
        with self.cond:
            self._floor = max(self._floor, step)
            for key in [k for k in self._items if k[2] < step]:
                del self._items[key]
            for key in [k for k in self._taken if k[2] < step]:
                del self._taken[key]

    def wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Waits until ``ready()`` (evaluated under the lock) or the deadline; True if ready.

        ``ready`` is re-evaluated on every put and notify, and at least every POLL_S (it may
        depend on time, e.g. a grace period).
        """
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not ready():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(min(left, POLL_S))
            return True
