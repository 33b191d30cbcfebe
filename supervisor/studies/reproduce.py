"""``python -m supervisor reproduce``: the paper's results, the ablations and the solve times.

Runs with the in-process reference runner (the same cores as the processes), two at a time:

- ``sim1``: paper Simulation 1 (Fig. 10: error < 0.1 m after 30 s);
- ``sim2``: paper Simulation 2 (Fig. 15: < 0.07 m after 30 s; Table 1: ~1650 broadcasts);
- ``periodic``: sim2 with H = 1 at every step (Table 1's first row);
- ``no-feso``, ``no-aux``, ``open-loop``: sim2 without the observer's compensation, without the
  auxiliary law, and with open-loop instead of held intervals;
- ``sim2-current``, ``current-no-feso``: sim2 in an ocean current (0.3 m/s Gauss-Markov and an
  eddy), with and without the observer's compensation;
- ``aux-newtons``, ``sim1-aux-newtons``: sim2 and sim1 with the auxiliary law's R2 read on
  newtons (``controller.auxiliary_weight``) instead of on tau / tau_max;
- ``speed``: sim2 through ``supervisor up`` (processes) against in-process, in one session.

It prints one table and writes ``reproduce.json`` in ``--out``. It takes about 6 minutes on two
cores; it is a benchmark, not a test.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from supervisor.reference import inprocess
from supervisor.results import summary as summary_mod
from supervisor.results.summary import SETTLE_S
from uuvsim import node
from uuvsim import scenario as scenario_mod
from uuvsim.scenario import Scenario

CASES = ("sim1", "sim2", "periodic", "no-feso", "no-aux", "open-loop", "sim2-current",
         "current-no-feso", "aux-newtons", "sim1-aux-newtons")
#: A thrust component counts as saturated within this share of tau_max.
SATURATED_WITHIN = 1e-6


def variant(case: str) -> Scenario:
    """The scenario of one case."""
    if case in ("sim1", "sim2-current"):
        return scenario_mod.load(case)
    base = scenario_mod.load({"current-no-feso": "sim2-current",
                              "sim1-aux-newtons": "sim1"}.get(case, "sim2"))
    c = base.controller
    no_feso = {"feso": dataclasses.replace(c.feso, enabled=False)}
    changes = {
        "sim2": {},
        "periodic": {"trigger": "periodic"},
        "no-feso": no_feso,
        "no-aux": {"auxiliary_law": False},
        "open-loop": {"interval": "open-loop"},
        "current-no-feso": no_feso,
        "aux-newtons": {"auxiliary_weight": "newtons"},
        "sim1-aux-newtons": {"auxiliary_weight": "newtons"},
    }[case]
    return dataclasses.replace(base, controller=dataclasses.replace(c, **changes))


def run_case(case: str, duration_s: float | None) -> dict:
    sc = variant(case)
    if duration_s is not None:
        sc = scenario_mod.with_overrides(sc, duration_s=min(duration_s, sc.duration_s))
    outer_ms, inner_ms = [], []
    # follower-steps with a thrust component at its bound, and all of them: whole run, t >= 30 s
    saturated = {"all": [0, 0], "after_30s": [0, 0]}
    tau_max = np.asarray(sc.controller.tau_max) * (1.0 - SATURATED_WITHIN)
    settle_step = int(round(SETTLE_S / sc.dt_s))

    def on_step(rec: inprocess.StepRecord) -> None:
        for out in rec.outputs.values():
            if out.triggered:
                outer_ms.append(out.solve_ms[0])
            inner_ms.append(out.solve_ms[1])
            hit = int(np.any(np.abs(out.tau) >= tau_max))
            for part in ("all", "after_30s") if rec.k >= settle_step else ("all",):
                saturated[part][0] += hit
                saturated[part][1] += 1

    summary = inprocess.run(sc, on_step)

    def stats(xs):
        return {"median": float(np.median(xs)), "p95": float(np.percentile(xs, 95)),
                "n": len(xs)} if xs else None

    return {"case": case, "summary": summary, "outer_ms": stats(outer_ms),
            "inner_ms": stats(inner_ms),
            "saturated_share": {k: n / total if total else None
                                for k, (n, total) in saturated.items()}}


def speed(out: Path, duration_s: float | None) -> dict:
    """Wall time of sim2 as processes and in-process, back to back in this session."""
    times = {}
    for mode in ("processes", "in-process"):
        folder = out / f"speed-{mode}"
        cmd = [sys.executable, "-m", "supervisor", "up", "--scenario", "sim2", "--out",
               str(folder), "--no-record"]
        if duration_s is not None:
            cmd += ["--duration", str(duration_s)]
        if mode == "in-process":
            cmd.append("--in-process")
        start = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        times[mode] = {"wall_s": time.perf_counter() - start,
                       "summary": summary_mod.read(folder).to_dict()}
    times["ratio"] = times["processes"]["wall_s"] / times["in-process"]["wall_s"]
    return times


def _num(value, width: int, digits: int) -> str:
    return "-".rjust(width) if value is None else f"{value:>{width}.{digits}f}"


def _pct(share: float | None) -> str:
    return "-" if share is None else f"{100 * share:.2f} %"


def table(results: list[dict]) -> str:
    lines = [f"{'case':15} {'UUV':>3} {'broadcasts':>10} {'max err>=30s':>12} "
             f"{'rms err>=30s':>12} {'settled s':>9} {'fallbacks':>9}"]
    for r in results:
        for i, f in r["summary"]["followers"].items():
            lines.append(f"{r['case']:15} {i:>3} {f['broadcasts']:>10} "
                         f"{_num(f['max_error_after_30s_m'], 12, 4)} "
                         f"{_num(f['rms_error_after_30s_m'], 12, 4)} "
                         f"{_num(f['settle_time_s'], 9, 1)} {f['solver_fallbacks']:>9}")
        if r["outer_ms"]:
            lines.append(f"{r['case']:15} solve ms: outer per trigger (all H) median "
                         f"{r['outer_ms']['median']:.2f} p95 {r['outer_ms']['p95']:.2f}; "
                         f"inner median {r['inner_ms']['median']:.2f} "
                         f"p95 {r['inner_ms']['p95']:.2f}; wall {r['summary']['wall_time_s']} s; "
                         f"thrust saturated in {_pct(r['saturated_share']['all'])} of steps, "
                         f"{_pct(r['saturated_share']['after_30s'])} after 30 s")
    return "\n".join(lines)


def main(argv=None) -> None:
    p = node.Parser(prog="python -m supervisor reproduce", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", default=",".join(CASES),
                   help=f"comma-separated subset of {','.join(CASES)}")
    p.add_argument("--speed", action="store_true", help="also time processes vs in-process")
    p.add_argument("--duration", type=float, help="cut every case short (s), for a quick look")
    p.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    p.add_argument("--out", type=Path, default=Path("runs/reproduce"))
    args = p.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        p.error(f"unknown cases {unknown}; choose from {', '.join(CASES)}")
    args.out.mkdir(parents=True, exist_ok=True)
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=ctx) as pool:
        futures = [pool.submit(run_case, c, args.duration) for c in cases]
        results = [f.result() for f in futures]
    report = {"cases": results}
    if args.speed:
        report["speed"] = speed(args.out, args.duration)
    (args.out / "reproduce.json").write_text(json.dumps(report, indent=2) + "\n")
    print(table(results))
    if args.speed:
        s = report["speed"]
        same = (s["processes"]["summary"]["trajectory_sha256"]
                == s["in-process"]["summary"]["trajectory_sha256"])
        print(f"speed: sim2 processes {s['processes']['wall_s']:.1f} s, in-process "
              f"{s['in-process']['wall_s']:.1f} s, ratio {s['ratio']:.2f}; "
              f"same trajectory: {same}")


if __name__ == "__main__":
    main()
