"""Who may speak on a run's bus: per-run credentials and the router's access control (pure).

Every process of a run logs in to the router with its own user name and a password drawn for this
run (Zenoh user-password authentication), and the router's access control list (default deny)
lets each user put only on its own streams (docs/architecture.md section 5):

- ``ocean``: ``state/*``, ``clock``, ``held``, ``plant``, ``control/ocean/0`` (membership
  announcements); answers the ``join``, ``hold`` and ``fault`` queries;
- ``leader``: ``tx/0``; ``channel``: ``rx/*``, ``channel``;
- ``vehicle-<i>``: ``cmd/<i>``, ``tx/<i>``, ``telemetry/<i>``; asks ``join/<i>`` (its own only);
- ``supervisor``: ``control/supervisor/0``; answers ``supervisor``, asks ``hold`` and
  ``fault``; ``cli`` (the fault commands): asks ``supervisor``;
- ``router`` (only for routers of ``supervisor router``, which link hosts): a router linked to
  this one carries everyone's messages. A router that links to another logs in to it as
  ``router``; the one it links to is known by its Zenoh id, which every router of a
  credentials folder writes into :data:`ROUTERS` when it starts (a user-password login only
  proves the side that connects).

Each may publish ``health`` and hold a liveliness token only under its own role and id. Every
user may subscribe to and receive everything of the run. A client without credentials, or with
a wrong password, cannot connect.

Credentials are files in a private folder (mode 0700, files 0600): ``users.txt``, the router's
dictionary (``user:password`` lines), and one ``<user>.json`` per user. A process is handed the
path of a file of its own in :data:`CREDENTIALS_ENV`, never a secret on its command line: the
supervisor writes it for that one start (:func:`hand_over`: its login, and the Zenoh id its
session must open with) and the process removes it once read (:func:`take`), so that a process
taken over later finds nobody's login but the files a user keeps. Sessions are known by those
ids: a child's is drawn by the supervisor, a fault command's (the ``cli`` login) proves its
password (:func:`cli_zid`); any other session on the run's router is foreign. Nothing here
imports zenoh.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
from pathlib import Path

from uuvsim import topics

#: The environment variable that holds the path of a process's credentials file.
CREDENTIALS_ENV = "UUVF_CREDENTIALS"
#: The router's dictionary file in a credentials folder.
DICTIONARY = "users.txt"
#: The Zenoh ids of the routers started with a credentials folder, one per line.
ROUTERS = "routers.txt"
SINGLE = ("ocean", "leader", "channel", "supervisor")
CLI = "cli"
ROUTER = "router"
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def user(role: str, ident: int) -> str:
    """The user name of a process: its role, or ``vehicle-<i>``."""
    if role == "vehicle":
        return f"vehicle-{ident}"
    if role not in SINGLE:
        raise ValueError(f"no user for role {role!r}")
    return role


def users(ids, linked: bool = False) -> list[str]:
    """Every user of a run with followers ``ids``; ``linked``: and :data:`ROUTER`, the login of
    routers linked to each other (several hosts). A single-router run has no such user: it
    would be a superuser that nothing of the run needs."""
    return [*SINGLE, *(user("vehicle", i) for i in ids), CLI, *([ROUTER] if linked else [])]


def write(folder: Path, names: list[str]) -> Path:
    """Draws a password for every user and writes the credentials folder; returns it."""
    folder = Path(folder)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    passwords = {name: secrets.token_urlsafe(24) for name in names}
    _private(folder / DICTIONARY, "".join(f"{n}:{p}\n" for n, p in passwords.items()))
    for name, password in passwords.items():
        _private(folder / f"{name}.json", json.dumps({"user": name, "password": password}))
    return folder


def _private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def read(path: Path) -> tuple[str, str]:
    """(user, password) from a credentials file; ValueError naming the file otherwise."""
    return _load(path)[0]


def _load(path: Path) -> tuple[tuple[str, str], dict]:
    """(user, password) and the whole map of a credentials file; ValueError naming it."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return (str(data["user"]), str(data["password"])), data
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"credentials file {path}: cannot be used ({err})") from None


def new_zid() -> str:
    """A Zenoh session id (16 random bytes, hex) for a child the supervisor starts."""
    return _salt(16)


def _salt(n: int) -> str:
    # Zenoh prints an id without its leading zeros: draw one that has none
    while True:
        text = secrets.token_hex(n)
        if text[0] != "0":
            return text


def cli_zid(password: str, salt: str | None = None) -> str:
    """A Zenoh session id that proves its session knew the ``cli`` password: 8 bytes of salt
    and 8 of HMAC-SHA256(password, salt), hex. ``salt`` None draws one."""
    salt = _salt(8) if salt is None else salt
    mac = hmac.new(password.encode(), bytes.fromhex(salt), hashlib.sha256).hexdigest()[:16]
    return salt + mac


def is_cli_zid(zid: str, password: str) -> bool:
    return len(zid) == 32 and hmac.compare_digest(cli_zid(password, zid[:16]), zid)


def hand_over(folder: Path, login: tuple[str, str], zid: str) -> Path:
    """Writes one start's credentials file in ``folder`` (private): the login and the Zenoh id
    the process's session opens with; the process removes it once read (:func:`take`)."""
    path = Path(folder) / f"{login[0]}-{secrets.token_hex(4)}.json"
    _private(path, json.dumps({"user": login[0], "password": login[1], "zid": zid,
                               "handed_over": True}))
    return path


def take(path: Path) -> tuple[tuple[str, str], str | None]:
    """(user, password) and the Zenoh id to open with (None: any) of a credentials file. A file
    the supervisor handed over is removed once read; a user's own (``<user>.json``) is kept.
    ValueError naming the file if it cannot be used."""
    login, data = _load(path)
    if data.get("handed_over"):
        Path(path).unlink(missing_ok=True)
    zid = data.get("zid")
    if zid is not None and not (isinstance(zid, str) and len(zid) == 32
                                and all(c in "0123456789abcdef" for c in zid)):
        raise ValueError(f"credentials file {path}: zid {zid!r} is not 32 hex digits")
    return login, zid


def add_router(folder: Path, zid: str) -> None:
    """Records a router's Zenoh id in the folder (for the routers that link to it)."""
    path = Path(folder) / ROUTERS
    known = known_routers(folder)
    _private(path, "".join(f"{z}\n" for z in [*known, zid] if z))


def known_routers(folder: Path) -> list[str]:
    path = Path(folder) / ROUTERS
    return path.read_text(encoding="utf-8").split() if path.is_file() else []


def acl(run: str, ids, routers: list[str] = (), linked: bool = False) -> dict:
    """The router's ``access_control`` config for run ``run`` ("*": any run) and followers
    ``ids``: default deny, and the rules of the module docstring; ``linked``: the router links
    to others (the :data:`ROUTER` user is granted; none is in a single-router run), and
    ``routers`` are the Zenoh ids of those it links to."""
    base = f"{topics.PREFIX}/{run}"
    rules, subjects, policies = [], [], []

    def allow(flows: list[str], messages: list[str], keys: list[str]) -> str:
        rule = f"r{len(rules)}"
        rules.append({"id": rule, "permission": "allow", "flows": flows, "messages": messages,
                      "key_exprs": [f"{base}/{k}" for k in keys]})
        return rule

    def grant(name: str, *own: str, zids: list[str] = ()) -> None:
        subjects.append({"id": name, "usernames": [name]})
        policies.append({"id": f"p-{name}", "subjects": [name], "rules": [*common, *own]})
        if zids:
            subjects.append({"id": f"{name}-links", "zids": list(zids)})
            policies.append({"id": f"p-{name}-links", "subjects": [f"{name}-links"],
                             "rules": [*common, *own]})

    # everyone: declare subscribers, see tokens, and receive what the router forwards
    common = [allow(["ingress"], ["declare_subscriber", "declare_liveliness_subscriber",
                                       "liveliness_query"], ["**"]),
              allow(["egress"], _ALL_MESSAGES, ["**"])]

    def speaks(role: str, ident: int, puts: list[str]) -> list[str]:
        alive = f"{topics.ALIVE}/{role}/{ident}/*"
        health = f"{topics.HEALTH.name}/{role}/{ident}"
        return [allow(["ingress"], ["put"], [*puts, health]),
                allow(["ingress"], ["liveliness_token"], [alive])]

    def answers(*names: str) -> str:
        return allow(["ingress"], ["declare_queryable", "reply"], list(names))

    def asks(*names: str) -> str:
        return allow(["ingress"], ["query"], list(names))

    s = topics
    grant("ocean", *speaks("ocean", 0, [f"{s.STATE.name}/*", s.CLOCK.name, s.HELD.name,
                                        s.PLANT.name, f"{s.CONTROL.name}/ocean/0"]),
          answers(f"{s.JOIN_QUERY}/*", s.HOLD_QUERY, s.FAULT_QUERY))
    grant("leader", *speaks("leader", 0, [f"{s.TX.name}/0"]))
    grant("channel", *speaks("channel", 0, [f"{s.INBOX.name}/*", s.CHANNEL.name]))
    for i in ids:
        grant(user("vehicle", i), *speaks("vehicle", i, [
            f"{s.COMMAND.name}/{i}", f"{s.TX.name}/{i}", f"{s.TELEMETRY.name}/{i}"]),
            asks(topics.join_query(i)))
    grant("supervisor", *speaks("supervisor", 0, [f"{s.CONTROL.name}/supervisor/0"]),
          answers(s.SUPERVISOR_QUERY), asks(s.HOLD_QUERY, s.FAULT_QUERY))
    grant(CLI, asks(s.SUPERVISOR_QUERY))
    if linked:
        grant(ROUTER, allow(["ingress"], _ALL_MESSAGES, ["**"]), zids=list(routers))
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
