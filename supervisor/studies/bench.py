"""``python -m supervisor bench``: how fast a scenario runs, in-process and through the processes.

For each scenario (default smoke, the transient of an approach, and sim2, mostly steady
state), runs ``supervisor up`` three times in this session, back to back and with the
recording on (the machine's speed drifts, so only numbers from one session compare):
``--in-process``, the processes over Zenoh, and ``--in-process --solver ipopt`` (the exact
reference of the outer NMPC). It prints one table per scenario (wall time, x real time, the
processes/in-process ratio, CPU seconds per role, outer solve per trigger (median, p95, p99,
max) and inner solve per step (median, p95), broadcasts, budget hits and max error, whether
the first two gave the same trajectory, and the default solver against ipopt), and, with both
smoke and sim2, smoke's outer p95 against sim2's outer median in time and in iterations per
trigger; it writes ``bench.json`` (scenario -> mode -> summary) in ``--out``. It is a benchmark
command, never a timed test.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from supervisor.results import summary as summary_mod
from uuvsim import node

#: The default scenarios: the transient (an approach) and the steady state. With both in a run
#: the bench also prints the transient's outer p95 against the steady median, in time and in
#: iterations (the iterations are the controller's, the same on any machine).
TRANSIENT, STEADY = "smoke", "sim2"
#: The runs: name -> extra ``supervisor up`` arguments.
MODES = {"in-process": ["--in-process"], "processes": [],
         "in-process-ipopt": ["--in-process", "--solver", "ipopt"]}


def run_mode(mode: str, scenario: str, out: Path, duration_s: float | None) -> dict:
    """One ``supervisor up`` run; its summary with the wall time seen from outside."""
    folder = out / mode
    cmd = [sys.executable, "-m", "supervisor", "up", "--scenario", scenario, "--out",
           str(folder), *MODES[mode]]
    if duration_s is not None:
        cmd += ["--duration", str(duration_s)]
    start = time.perf_counter()
    done = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {done.returncode}:\n"
                           f"{done.stderr[-2000:]}")
    summary = summary_mod.read(folder).to_dict()
    return {"mode": mode, "wall_s": wall, "summary": summary}


def _roles(cpu: dict[str, float]) -> dict[str, float]:
    """CPU seconds per role: the vehicles summed, the rest as they are."""
    out: dict[str, float] = {}
    for name, seconds in cpu.items():
        role = "vehicles" if name.startswith("vehicle-") else name
        out[role] = out.get(role, 0.0) + seconds
    return out


def table(results: dict[str, dict]) -> str:
    rows = []
    for mode in MODES:
        r = results[mode]
        s = r["summary"]
        sim_s = s["steps"] * s["dt_s"]
        solve = s["solve_ms"]
        outer, inner = solve["outer_per_trigger"] or {}, solve["inner_per_step"] or {}
        its = s.get("outer_iterations_per_trigger") or {}
        followers = s["followers"].values()
        broadcasts = [f["broadcasts"] for f in followers]
        hits = sum(f.get("outer_budget_hits", 0) for f in followers)
        errors = [f["max_error_after_30s_m"] for f in followers
                  if f["max_error_after_30s_m"] is not None]
        roles = ", ".join(f"{k} {v:.1f}" for k, v in _roles(s["cpu_s"]).items())
        error = f"{max(errors):.4f} m" if errors else "- (the run ends before 30 s)"
        rows.append(
            f"{mode:16}  wall {r['wall_s']:7.1f} s  x{sim_s / r['wall_s']:6.1f} real time  "
            f"outer/trigger median {outer.get('median', float('nan')):.2f} ms "
            f"p95 {outer.get('p95', float('nan')):.2f} p99 {outer.get('p99', float('nan')):.2f} "
            f"max {outer.get('max', float('nan')):.2f}  inner/step median "
            f"{inner.get('median', float('nan')):.3f} ms p95 {inner.get('p95', float('nan')):.3f}"
            f"\n{'':16}  outer iterations/trigger median {its.get('median', float('nan')):.0f} "
            f"p95 {its.get('p95', float('nan')):.0f} max {its.get('max', float('nan')):.0f}  "
            f"broadcasts {min(broadcasts)}-{max(broadcasts)}  outer budget hits {hits}"
            f"\n{'':16}  max error after 30 s {error}  CPU s: {roles}")
    a, b = results["processes"], results["in-process"]
    same = a["summary"]["trajectory_sha256"] == b["summary"]["trajectory_sha256"]
    rows.append(f"processes / in-process wall: {a['wall_s'] / b['wall_s']:.2f}; "
                f"same trajectory: {same}")
    ref = results["in-process-ipopt"]
    rows.append(f"in-process, default solver / ipopt: wall {b['wall_s'] / ref['wall_s']:.2f}, "
                f"outer median {_outer_median(b) / _outer_median(ref):.2f}")
    return "\n".join(rows)


def transient_against_steady(results: dict[str, dict]) -> str | None:
    """One line: TRANSIENT's outer p95 over STEADY's outer median in-process, in ms and in
    iterations per trigger (None unless both were run)."""
    if TRANSIENT not in results or STEADY not in results:
        return None
    a, b = (results[n]["in-process"]["summary"] for n in (TRANSIENT, STEADY))
    ta, tb = a["solve_ms"]["outer_per_trigger"], b["solve_ms"]["outer_per_trigger"]
    ia, ib = a.get("outer_iterations_per_trigger"), b.get("outer_iterations_per_trigger")
    if not (ta and tb and ia and ib):
        return None
    return (f"{TRANSIENT} outer p95 / {STEADY} outer median, in-process: "
            f"{ta['p95']:.2f} / {tb['median']:.2f} ms = {ta['p95'] / tb['median']:.2f}; "
            f"in iterations per trigger {ia['p95']:.0f} / {ib['median']:.0f} = "
            f"{ia['p95'] / ib['median']:.2f}")


def _outer_median(run: dict) -> float:
    outer = run["summary"]["solve_ms"]["outer_per_trigger"]
    return outer["median"] if outer else float("nan")


def main(argv=None) -> None:
    p = node.Parser(prog="python -m supervisor bench", description=__doc__,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=f"{TRANSIENT},{STEADY}",
                   help="shipped names or TOML paths, comma-separated (default smoke,sim2)")
    p.add_argument("--duration", type=float, help="cut every scenario short (s)")
    p.add_argument("--out", type=Path, help="folder for every run and bench.json "
                   "(default runs/bench-<time>)")
    args = p.parse_args(argv)
    if args.duration is not None and args.duration <= 0:
        p.error(f"--duration must be positive, got {args.duration}")
    names = [n.strip() for n in args.scenario.split(",")]
    if not all(names) or len({Path(n).stem for n in names}) != len(names):
        p.error(f"--scenario {args.scenario!r}: a comma-separated list of distinct names "
                f"(each run goes to a folder named after its file's stem)")
    out = args.out or Path("runs") / f"bench-{time.strftime('%Y%m%d-%H%M%S')}"
    if out.exists() and any(out.iterdir()):
        p.exit(2, f"{p.prog}: error: --out {out}: folder exists and is not empty "
                  f"(choose another; nothing was overwritten)\n")
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    for name in names:
        runs = results[name] = {}
        for mode in MODES:
            print(f"bench: {name} {mode} ...", file=sys.stderr, flush=True)
            try:
                runs[mode] = run_mode(mode, name, out / Path(name).stem, args.duration)
            except RuntimeError as err:
                p.exit(1, f"{p.prog}: error: {err}\n")
        runs["ratio"] = runs["processes"]["wall_s"] / runs["in-process"]["wall_s"]
    (out / "bench.json").write_text(json.dumps(results, indent=2) + "\n")
    for name, runs in results.items():
        print(f"== {name}")
        print(table(runs))
    both = transient_against_steady({Path(n).stem: results[n] for n in results})
    if both is not None:
        print(both)
    print(f"written: {out / 'bench.json'}")
