"""``python -m supervisor router``: a standalone Zenoh router from the package itself.

For runs across hosts (docs/running.md "On several hosts"): it listens on ``--listen``, admits
only the users of its credentials folder (written at first start, or reused: routers linked to each
other share one folder, copied to each host after the router it links to has started, since
that router writes its id there), applies the access control of :func:`uuvsim.access.acl` for
any run with the followers of ``--scenario``, and links to the routers of ``--connect``.
``--tls CERT KEY CA`` gives mutual TLS on ``tls/`` endpoints. It runs until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from uuvsim import access, bus, node, scenario


def add_parser(sub) -> None:
    r = sub.add_parser("router", help="a standalone Zenoh router with login and access control")
    r.add_argument("--listen", default="tcp/127.0.0.1:7447",
                   help="endpoint to listen on (default tcp/127.0.0.1:7447; tls/HOST:PORT "
                        "with --tls)")
    r.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to link to (repeatable)")
    r.add_argument("--credentials", type=Path, required=True, metavar="DIR",
                   help="credentials folder: written if it does not exist, else used as it is")
    r.add_argument("--scenario", default="sim2",
                   help="whose followers may log in (default sim2: ids 1-6)")
    r.add_argument("--tls", nargs=3, type=Path, metavar=("CERT", "KEY", "CA"),
                   help="mutual TLS: this router's certificate and key, and the CA")
    r.add_argument("--allow-plain", action="store_true",
                   help="let a plain tcp/ endpoint listen beyond loopback (its traffic, "
                        "logins included, crosses the network unencrypted: use tls/)")
    r.add_argument("--deadline", type=float, default=node.DEFAULT_DEADLINE_S,
                   help="the deadline of the runs it serves (s): a client that does not answer "
                        "for twice as long loses its session (default 5)")


#: Hosts of a listen endpoint that keep its traffic on the machine.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")


def plain_beyond_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` is a plain (not TLS) one that listens beyond loopback."""
    proto, _, address = endpoint.partition("/")
    host = address.rsplit(":", 1)[0]
    return proto != "tls" and host not in LOOPBACK_HOSTS


def run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    try:
        ids = scenario.load(args.scenario).follower_ids
    except scenario.ScenarioError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    if plain_beyond_loopback(args.listen):
        if not args.allow_plain:
            p.exit(2, f"{p.prog}: error: --listen {args.listen}: a plain endpoint beyond "
                      f"loopback sends every login and message in clear; use tls/ with --tls, "
                      f"or give --allow-plain on a network you trust\n")
        print(f"warning: {args.listen} listens beyond loopback without TLS (--allow-plain)",
              file=sys.stderr, flush=True)
    folder = args.credentials
    if (folder / access.DICTIONARY).is_file():
        missing = [u for u in access.users(ids, linked=True)
                   if not (folder / f"{u}.json").is_file()]
        if missing:
            p.exit(2, f"{p.prog}: error: --credentials {folder}: no file for {missing} "
                      f"(written for another scenario's fleet?)\n")
    elif folder.exists() and any(folder.iterdir()):
        p.exit(2, f"{p.prog}: error: --credentials {folder}: not empty and not a credentials "
                  f"folder\n")
    else:
        access.write(folder, access.users(ids, linked=True))
    tls = bus.Tls(*args.tls) if args.tls else None
    # every router of this command grants access.ROUTER (others may link to it); ``peers``
    # are the routers it links to itself, known by their Zenoh ids
    peers = access.known_routers(folder) if args.connect else []
    try:
        session, endpoint = bus.open_router(args.listen, folder,
                                            access.acl("*", ids, peers, linked=True),
                                            args.connect, tls, node.lease_for(args.deadline))
    except ValueError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    except Exception as err:  # zenoh's ZError
        p.exit(1, f"{p.prog}: error: cannot open a router on {args.listen}: {err}\n")
    access.add_router(folder, str(session.zid()))
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"router on {endpoint}; credentials in {folder}", flush=True)
    print(f"  python -m supervisor up --connect {endpoint} --credentials {folder} ...",
          flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0
