"""The ``supervisor`` command line (docs/architecture.md section 1).

``up`` runs a scenario; ``kill I``, ``restart I``, ``stop I``, ``cont I``, ``status`` and
``resume`` (a run started ``--paused``) talk to a running supervisor over Zenoh, found by
``--run ID`` or as the only run going on this machine (with the run's own ``cli``
credentials); ``router`` runs a standalone Zenoh router with authentication and access
control, for runs across hosts (supervisor.run.router); the studies are modules of
supervisor.studies, each with its own ``main``: ``reproduce`` runs the paper reproductions,
``bench`` times a scenario in-process and through the processes, ``report DIR`` draws a
run's figures, ``sweep`` runs a grid of parameters and seeds, ``margin`` the spread of the
outer solvers' costs.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from supervisor.results import summary
from supervisor.run import fleet, launcher, router
from supervisor.run.options import RunOptions
from uuvsim import access, bus, node, scenario, topics


def _positive(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return value
    return parse


def _sim_time(text: str) -> tuple[float, str]:
    """``40`` / ``40s`` (seconds of simulated time) or ``200steps``: (value, unit)."""
    t = text.strip().lower()
    unit = "steps" if t.endswith("steps") else "s"
    number = t.removesuffix("steps").removesuffix("s")
    try:
        value = float(number)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds (40, 40s) or steps (200steps), "
                                         f"got {text!r}") from None
    if value < 0 or (unit == "steps" and value != int(value)):
        raise argparse.ArgumentTypeError(f"must be a non-negative time, got {text!r}")
    return value, unit


def _steps(t: tuple[float, str], dt: float) -> int:
    value, unit = t
    return int(value) if unit == "steps" else int(round(value / dt))


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if not (n in fleet.INFRASTRUCTURE or n == "vehicles"
                                    or (n.startswith("vehicle-") and n[8:].isdigit()))]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown process names {bad or [text]} (use ocean, "
                                         f"leader, channel, vehicles, vehicle-<id>)")
    return names


#: Commands that are studies of their own (``supervisor.studies.<name>.main``), with their help
#: line.
TOOLS = {
    "reproduce": "paper reproductions and benchmarks, long",
    "bench": "speed: in-process against processes",
    "report": "paper-style figures and Table 1 of a run folder",
    "margin": "the spread of the outer solvers' costs, and the margin of rule (20) it gives",
    "sweep": "a grid of scenario parameters and seeds, in parallel",
}


def build_parser() -> argparse.ArgumentParser:
    p = node.Parser(prog="python -m supervisor",
                                description="Run and supervise a multi-UUV co-simulation.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=node.Parser)
    up = sub.add_parser("up", help="run a scenario and record it")
    up.add_argument("--scenario", default="smoke",
                    help=f"shipped name ({', '.join(scenario.shipped())}) or a TOML path "
                         f"(default: smoke)")
    up.add_argument("--set", dest="settings", action="append", default=[],
                    metavar="KEY=VALUE",
                    help="override one scenario key, e.g. controller.hbar=2 (repeatable; "
                         "checked like the file)")
    up.add_argument("--out", type=Path, help="run folder (default runs/<time>-<scenario>/)")
    up.add_argument("--seed", type=int, help="override the scenario's seed")
    up.add_argument("--duration", type=_positive(float), help="cut the scenario short (s)")
    up.add_argument("--solver", choices=scenario.SOLVERS,
                    help="outer NMPC solver, overriding the scenario's controller.solver "
                         "(ipopt: the exact reference)")
    up.add_argument("--in-process", action="store_true",
                    help="reference runner: same cores, one process, no Zenoh")
    up.add_argument("--connect", help="use an existing Zenoh router at this endpoint")
    up.add_argument("--credentials", type=Path, metavar="DIR",
                    help="with --connect: that router's credentials folder (from "
                         "'supervisor router'); without --connect: the logins the run's own "
                         "router takes (kept as they are; by default it draws its own and "
                         "keeps only the fault commands' once every process has its own)")
    up.add_argument("--tls", nargs=3, type=Path, metavar=("CERT", "KEY", "CA"),
                    help="with --connect to a tls/ endpoint: mutual TLS files")
    up.add_argument("--run", type=node.run_id_arg, metavar="ID",
                    help="run id (key namespace; default: made from the run folder), for "
                         "processes started by hand on other hosts")
    up.add_argument("--start", type=_names, metavar="NAMES",
                    help="with --connect: start only these processes, e.g. "
                         "ocean,leader,channel or vehicle-3 or vehicles (default: all); the "
                         "others are started by hand, on other hosts")
    up.add_argument("--deadline", type=_positive(float), default=node.DEFAULT_DEADLINE_S,
                    help="wall-clock deadline of every lockstep wait (s)")
    up.add_argument("--realtime", action="store_true",
                    help="the ocean ticks on the wall clock; late commands apply when they "
                         "arrive (processes only)")
    up.add_argument("--speed", type=_positive(float), default=1.0,
                    help="with --realtime: this many times faster than real time (default 1)")
    up.add_argument("--paused", action="store_true",
                    help=f"hold the run at step {topics.PAUSE_STEP} until 'supervisor resume' "
                         f"(to schedule faults first; processes, lockstep only)")
    up.add_argument("--no-record", action="store_true", help="skip the .rrd recording")
    up.add_argument("--faults-from", type=Path, metavar="SUMMARY",
                    help="replace the scenario's [[faults]] by those a run carried out (its "
                         "summary.json): a terminal session replayed")
    up.add_argument("--log-level", default="INFO")
    for action, text in (("kill", "SIGKILL a vehicle"),
                         ("restart", "restart a vehicle (killing it first if it runs)"),
                         ("stop", "SIGSTOP a vehicle (a hung process)"),
                         ("cont", "SIGCONT a stopped vehicle")):
        f = sub.add_parser(action, help=text)
        f.add_argument("target", type=int, help="vehicle id")
        f.add_argument("--run", help="run id (default: the only run going)")
        f.add_argument("--at", type=_sim_time, metavar="T",
                       help="when, in simulated time: seconds (40, 40s) or steps (200steps); "
                            "default: the next step")
        if action == "stop":
            f.add_argument("--for", dest="for_", type=_sim_time, metavar="T",
                           help="continue it this much simulated time later (s or steps)")
    st = sub.add_parser("status", help="the processes of a running fleet")
    st.add_argument("--run", help="run id (default: the only run going)")
    rs = sub.add_parser("resume", help="let a run started with 'up --paused' go on")
    rs.add_argument("--run", help="run id (default: the only run going)")
    router.add_parser(sub)
    for name, text in TOOLS.items():   # listed here; each parses its own arguments
        sub.add_parser(name, help=f"{text} (see --help)", add_help=False)
    return p


def cmd_up(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    try:
        sc = scenario.with_overrides(scenario.load(args.scenario, _settings(args.settings)),
                                     args.seed, args.duration, args.solver)
        if args.faults_from is not None:
            sc = scenario.with_faults(sc, _faults_of(args.faults_from), str(args.faults_from))
    except scenario.ScenarioError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    if args.tls and not args.connect:
        p.exit(2, f"{p.prog}: error: --tls is for --connect (a run's own router listens on "
                  f"loopback)\n")
    if args.credentials is not None and not (args.credentials / access.DICTIONARY).is_file():
        p.exit(2, f"{p.prog}: error: --credentials {args.credentials}: not a credentials "
                  f"folder (no {access.DICTIONARY}; 'supervisor router' writes one)\n")
    if args.start and not args.connect:
        p.exit(2, f"{p.prog}: error: --start is for --connect (processes on other hosts "
                  f"need a router they can reach)\n")
    if args.realtime and args.in_process:
        p.exit(2, f"{p.prog}: error: --realtime needs the processes (not --in-process)\n")
    if args.paused and (args.in_process or args.realtime):
        p.exit(2, f"{p.prog}: error: --paused is for a lockstep run of the processes (not "
                  f"--in-process or --realtime)\n")
    start = None
    if args.start:
        start = {n for n in args.start if n != "vehicles"}
        if "vehicles" in args.start:
            start |= {f"vehicle-{i}" for i in sc.follower_ids}
        unknown = sorted(n for n in start if n.startswith("vehicle-")
                         and int(n[8:]) not in sc.follower_ids)
        if unknown:
            p.exit(2, f"{p.prog}: error: --start {','.join(unknown)}: no such follower in "
                      f"{sc.name} (followers: {list(sc.follower_ids)})\n")
    if args.credentials and not (args.credentials / "supervisor.json").is_file():
        p.exit(2, f"{p.prog}: error: --credentials {args.credentials}: no supervisor.json "
                  f"(a folder written by 'python -m supervisor router')\n")
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        options = RunOptions(connect=args.connect, deadline_s=args.deadline,
                             record=not args.no_record,
                             realtime=args.speed if args.realtime else None,
                             credentials=args.credentials,
                             tls=None if args.tls is None else tuple(args.tls),
                             only=None if start is None else frozenset(start),
                             paused=args.paused)
        out_dir, result, status = launcher.start(sc, args.out, in_process=args.in_process,
                                                 options=options, stop=stop, run_id=args.run)
    except launcher.RunFolderError as err:
        p.exit(2, f"{p.prog}: error: --out {err}\n")
    print(summary.table(result))
    if options.record:
        print(f"run folder: {out_dir}  (open the recording with: rerun {out_dir / 'run.rrd'})")
    else:
        print(f"run folder: {out_dir}  (no recording: --no-record)")
    return status


def _settings(texts: list[str]) -> dict[str, object]:
    """``--set KEY=VALUE`` options as a dict (scenario.ScenarioError if malformed)."""
    settings = {}
    for text in texts:
        key, values = scenario.parse_setting(text)
        if len(values) != 1:
            raise scenario.ScenarioError(f"--set {text}: one value per key for a run (a grid "
                                         f"of values is for 'supervisor sweep')")
        settings[key] = values[0]
    return settings


def _faults_of(path: Path) -> list:
    """The ``faults`` a run's summary.json lists (scenario.ScenarioError if unreadable)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        faults = data["faults"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise scenario.ScenarioError(f"--faults-from {path}: not a run summary ({err})") from None
    if not isinstance(faults, list):
        raise scenario.ScenarioError(f"--faults-from {path}: faults: expected a list")
    return faults


#: How long a fault command waits for a fault due now to be carried out (s).
FAULT_WAIT_S = 30.0


def cmd_fault(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    runs = fleet.running()
    if args.run is not None:
        runs = [r for r in runs if r["run"] == args.run]
    if not runs:
        p.exit(2, f"{p.prog}: error: no running fleet"
                  f"{f' with run id {args.run}' if args.run else ''} on this machine\n")
    if len(runs) > 1:
        names = ", ".join(r["run"] for r in runs)
        p.exit(2, f"{p.prog}: error: several runs are going ({names}): choose one with --run\n")
    run = runs[0]
    login = (Path(run["credentials"]) / f"{access.CLI}.json"
             if run.get("credentials") else None)
    with bus.Bus(run["endpoint"], run["run"], "supervisor", 1, login) as b:
        status = _ask(b, "action=status")
        if status is None or args.command == "status":
            answer = status
        elif args.command == "resume":
            answer = _ask(b, "action=resume")
        else:
            dt = status["dt_s"]
            params = f"action={args.command}&target={args.target}"
            if args.at is not None:
                params += f"&at={_steps(args.at, dt)}"
            if getattr(args, "for_", None) is not None:
                params += f"&for={max(1, _steps(args.for_, dt))}"
            answer = _ask(b, params)
            if answer is not None and "step" in answer and args.at is None:
                answer = _wait_done(b, args.command, args.target, answer)
    if answer is None:
        print(f"error: the supervisor of run {run['run']} did not answer", file=sys.stderr)
        return 1
    if "error" in answer:
        print(f"error: {answer['error']}", file=sys.stderr)
        return 1
    if args.command == "status":
        print(f"run {answer['run']} ({answer['scenario']}): step {answer['step']}/"
              f"{answer['steps']}{' (paused)' if answer.get('paused') else ''}")
        for name, proc in answer["processes"].items():
            print(f"  {name:12} pid {proc['pid']:>7}  {proc['state']}")
    else:
        print(answer["ok"])
    return 0


def _ask(b: bus.Bus, params: str) -> dict | None:
    reply = b.ask(topics.SUPERVISOR_QUERY, params, timeout_s=10.0)
    return None if reply is None else json.loads(reply)


def _wait_done(b: bus.Bus, action: str, target: int, scheduled: dict) -> dict:
    """Waits until a fault due now has been carried out; its result, or the schedule."""
    deadline = time.monotonic() + FAULT_WAIT_S
    while time.monotonic() < deadline:
        status = _ask(b, "action=status")
        for f in (status or {}).get("faults", []):
            if (f["step"], f["action"], f["target"]) == (scheduled["step"], action, target):
                return {"ok": f"{f['result']} at step {f['step']}"}
        time.sleep(0.1)
    return scheduled


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] and argv[0] in TOOLS:
        # imported on demand: matplotlib, dask and the like load only for the tool that needs them
        importlib.import_module(f"supervisor.studies.{argv[0]}").main(argv[1:])
        return
    p = build_parser()
    args = p.parse_args(argv)
    logging.basicConfig(level=getattr(args, "log_level", "INFO").upper(), stream=sys.stderr,
                        format="%(asctime)s supervisor %(levelname)s %(message)s")
    if args.command == "up":
        raise SystemExit(cmd_up(args, p))
    if args.command == "router":
        raise SystemExit(router.run(args, p))
    raise SystemExit(cmd_fault(args, p))
