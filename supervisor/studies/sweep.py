"""``python -m supervisor sweep``: a grid of scenario parameters and seeds, run in parallel.

    python -m supervisor sweep --scenario sim2 --set controller.hbar=1.5,2,3 \\
        --set controller.h_max=5,10 --seeds 0-4 --out runs/sweep

runs every combination of the ``--set`` values and the seeds (here 3 x 2 x 5 = 30 cases) with
the in-process reference runner, one case per core (``--jobs``), or on a Dask distributed
scheduler (``--cluster tcp://HOST:PORT``: only the executor changes; every worker needs this
package installed, and its numeric libraries pinned to one thread as uuvsim.threads does). It
writes into ``--out``:

- ``cases/<id>.json``: each case's parameters, seed and full run summary, as it finishes. The id
  is a hash of the case's resolved scenario, so a second call skips the cases already done (and
  re-runs one whose scenario file has changed since);
- ``sweep.parquet`` and ``sweep.csv``: one row per case of the grid (the parameters, the seed,
  broadcasts per follower, the max and RMS error after 30 s, the settle time, the channel's
  shares of copies delivered / lost / collided / half-duplex / late / superseded, its mean and
  max delay, mean packet bytes and the compact frame's rebuilt error, the offered load and
  airtime use of the medium, the followers' lost-link steps, their outer budget hits, the
  outer solve per trigger (median, p95, max: ms) and its iterations per trigger (median,
  p95, max), wall time);
- ``pareto.png`` / ``.svg``: broadcasts against the max error, the non-dominated cases joined,
  with the paper's Table 1 point marked when the runs are as long as Simulation 2's, and with
  the acoustic model ``airtime.png`` / ``.svg``: the medium's airtime use against the max
  error (needs matplotlib, the ``report`` extra).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from supervisor.reference import inprocess
from supervisor.results import summary as summary_mod
from uuvsim import node, scenario
from uuvsim.files import write_json
from uuvsim.scenario import Scenario

#: How long ``--cluster`` tries to reach its scheduler (s).
CONNECT_TIMEOUT_S = 5


class SweepError(Exception):
    """A sweep that cannot run as asked; one line that says why."""


def parse_seeds(text: str) -> list[int]:
    """``0-4``, ``0,2,7`` or a mix (``0-2,9``): the seeds, in order, without repeats."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                items = range(lo, hi + 1)
            else:
                items = [int(part)]
        except ValueError:
            raise SweepError(f"--seeds {text}: expected seeds like 0-4 or 0,2,7") from None
        seeds += [s for s in items if s not in seeds]
    if any(s < 0 for s in seeds):
        raise SweepError(f"--seeds {text}: seeds must be >= 0")
    return seeds


def grid(base: str, settings: list[str], seeds: list[int] | None,
         duration_s: float | None = None) -> list[dict]:
    """Every case of the grid, each checked by the scenario loader:
    ``{"params": {key: value}, "seed", "scenario": <resolved tables>, "id"}``."""
    axes: dict[str, list] = {}
    for text in settings:
        key, values = scenario.parse_setting(text)
        if key in axes:
            raise SweepError(f"--set {key}: given twice (list its values once: {key}=a,b)")
        axes[key] = values
    return cases_of(base, axes, seeds, duration_s)


def cases_of(base: str, axes: dict[str, list], seeds: list[int] | None,
             duration_s: float | None = None) -> list[dict]:
    """The cases of the grid of ``axes`` (dotted key -> its values) and ``seeds`` (grid)."""
    if "seed" in axes:
        raise SweepError("--set seed: use --seeds")
    empty = [key for key, values in axes.items() if not list(values)]
    if empty:
        raise SweepError(f"--set {empty[0]}: no values")
    cases = []
    for combo in itertools.product(*axes.values()):
        sc = scenario.load(base, dict(zip(axes, combo, strict=True)))
        for seed in (seeds if seeds is not None else [sc.seed]):
            case_sc = scenario.with_overrides(sc, seed=seed, duration_s=duration_s)
            tables = scenario.to_dict(case_sc)
            # each value as the scenario took it (2 -> 2.0 for a float key)
            params = {key: _lookup(tables, key) for key in axes}
            digest = hashlib.sha256(json.dumps(tables, sort_keys=True).encode()).hexdigest()
            cases.append({"params": params, "seed": seed, "scenario": tables,
                          "id": digest[:16]})
    return cases


def _lookup(tables: dict, key: str):
    for part in key.split("."):
        tables = tables[part]
    return tables


def run_case(case: dict) -> dict:
    """Runs one case in this process (a pool's or a Dask worker's); its record."""
    sc: Scenario = scenario.from_dict(case["scenario"], f"case {case['id']}")
    start = time.perf_counter()
    summary = inprocess.run(sc)
    return {"id": case["id"], "params": case["params"], "seed": case["seed"],
            "scenario_name": sc.name, "wall_s": round(time.perf_counter() - start, 3),
            "summary": summary}


def row(record: dict) -> dict:
    """One line of sweep.parquet from a case record."""
    s = record["summary"]
    f = s["followers"]
    broadcasts = {f"broadcasts_uuv{i}": v["broadcasts"] for i, v in f.items()}
    maxes = [v["max_error_after_30s_m"] for v in f.values()]
    rms = [v["rms_error_after_30s_m"] for v in f.values()]
    settles = [v["settle_time_s"] for v in f.values()]
    counts = list(broadcasts.values())
    return {
        "case": record["id"], "scenario": record["scenario_name"],
        **{k: _cell(v) for k, v in record["params"].items()}, "seed": record["seed"],
        "steps": s["steps"],
        "broadcasts_mean": sum(counts) / len(counts), "broadcasts_min": min(counts),
        "broadcasts_max": max(counts), **broadcasts,
        "max_error_m": None if None in maxes else max(maxes),
        "rms_error_m": None if None in rms else math.sqrt(sum(r * r for r in rms) / len(rms)),
        "settle_time_s": None if None in settles else max(settles),
        "solver_fallbacks": sum(v["solver_fallbacks"] for v in f.values()),
        "lost_link_steps": sum(v.get("lost_link_steps", 0) for v in f.values()),
        "outer_budget_hits": sum(v.get("outer_budget_hits", 0) for v in f.values()),
        **_solve_columns(s.get("solve_ms") or {}),
        **_iteration_columns(s.get("outer_iterations_per_trigger") or {}),
        **_channel_columns(s["channel"]),
        "wall_s": record["wall_s"], "trajectory_sha256": s["trajectory_sha256"],
    }


#: The summary's channel counts that become a share of the copies sent (sweep columns).
CHANNEL_SHARES = ("delivered", "lost", "collided", "half_duplex", "late", "superseded")
#: ... and those copied as they are (None in a case recorded before they existed).
CHANNEL_VALUES = ("mean_delay_steps", "max_delay_steps", "mean_packet_bytes",
                  "max_rebuilt_error_m", "offered_load", "airtime_use")


def _solve_columns(solve_ms: dict) -> dict:
    """The outer solve per trigger (ms: median, p95, max; None without triggers): the
    machine's, like wall_s."""
    outer = solve_ms.get("outer_per_trigger") or {}
    return {f"outer_{k}_ms": outer.get(k) for k in ("median", "p95", "max")}


def _iteration_columns(per_trigger: dict) -> dict:
    """The outer solver's iterations per trigger (median, p95, max; None without triggers, or
    in a case recorded before they were counted): the controller's, not the machine's."""
    return {f"outer_iterations_{k}": per_trigger.get(k) for k in ("median", "p95", "max")}


def _channel_columns(ch: dict) -> dict:
    sent = ch["sent"]
    shares = {f"{k}_share": (ch[k] / sent if sent and k in ch else None)
              for k in CHANNEL_SHARES}
    return {**shares, **{k: ch.get(k) for k in CHANNEL_VALUES}}


def _cell(value):
    """A parameter value as a table cell: arrays as their TOML-like text."""
    return json.dumps(value) if isinstance(value, list | dict) else value


class Progress:
    """``cases done/total, running, ETA`` on one line (a tty) or a line per finished case."""

    def __init__(self, total: int, workers: int, stream=None):
        self.total, self.workers = total, max(1, workers)
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.monotonic()
        self.done = 0

    def show(self, last: str = "") -> None:
        elapsed = time.monotonic() - self.start
        left = self.total - self.done
        running = min(left, self.workers)
        eta = (f"ETA {_clock(elapsed / self.done * left)}" if self.done and left
               else "ETA -" if left else f"took {_clock(elapsed)}")
        width = 24
        bar = "#" * round(width * self.done / max(self.total, 1))
        text = (f"[{bar:<{width}}] {self.done}/{self.total} cases done, {running} running, "
                f"{eta}{f'  (last: {last})' if last else ''}")
        if self.tty:
            self.stream.write("\r" + text[:160].ljust(160))
        elif last or not self.done:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m}m{s:02d}s" if m else f"{s}s"


def execute(cases: list[dict], folder: Path, jobs: int, cluster: str | None = None,
            progress: Progress | None = None) -> list[dict]:
    """Runs the cases not done yet (``folder/cases/<id>.json``); every case's record, in grid
    order."""
    done_dir = folder / "cases"
    done_dir.mkdir(parents=True, exist_ok=True)
    records: dict[str, dict] = {}
    for case in cases:
        path = done_dir / f"{case['id']}.json"
        if path.is_file():
            # a torn file (a crash while writing) is not done: the case runs again
            with contextlib.suppress(ValueError):
                records[case["id"]] = json.loads(path.read_text("utf-8"))
    todo = [c for c in cases if c["id"] not in records]
    progress = progress or Progress(len(cases), jobs)
    progress.done = len(cases) - len(todo)

    def finished(record: dict) -> None:
        write_json(done_dir / f"{record['id']}.json", record, indent=1)
        records[record["id"]] = record
        progress.done += 1
        label = ", ".join(f"{k}={_cell(v)}" for k, v in record["params"].items())
        progress.show(f"{label}{', ' if label else ''}seed {record['seed']}")

    if not todo:
        print(f"all {len(cases)} cases are done already (in {done_dir}): nothing to run",
              file=sys.stderr)
    else:
        progress.show()
        try:
            if cluster:
                _on_cluster(todo, cluster, finished)
            else:
                _on_cores(todo, jobs, finished)
        finally:
            progress.close()
    return [{**records[c["id"]], "params": c["params"]} for c in cases]


def _on_cores(todo: list[dict], jobs: int, finished: Callable[[dict], None]) -> None:
    """The cases on this machine: one at a time in this process (``jobs`` = 1: no pool, so
    that a script or a notebook may call it as it is), else in a pool of fresh processes."""
    if jobs == 1:
        for case in todo:
            finished(run_case(case))
        return
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = [pool.submit(run_case, c) for c in todo]
        try:
            for future in concurrent.futures.as_completed(futures):
                finished(future.result())
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _on_cluster(todo: list[dict], address: str, finished: Callable[[dict], None]) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SweepError("--cluster needs dask distributed: pip install -e '.[cluster]'") from None
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as err:
        raise SweepError(f"--cluster {address}: cannot reach the scheduler ({err})") from None
    with client:
        futures = [client.submit(run_case, c, key=f"uuv-case-{c['id']}", pure=False)
                   for c in todo]
        for future in as_completed(futures):
            finished(future.result())


def write_tables(records: list[dict], folder: Path) -> pa.Table:
    rows = [row(r) for r in records]
    names = list(dict.fromkeys(k for r in rows for k in r))
    table = pa.table({n: [r.get(n) for r in rows] for n in names})
    for name, write in (("sweep.parquet", pq.write_table), ("sweep.csv", pacsv.write_csv)):
        tmp = folder / f"{name}.tmp"
        write(table, tmp)
        tmp.replace(folder / name)
    return table


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats on both (fewer broadcasts, smaller error),
    in order of broadcasts."""
    order = sorted(range(len(points)), key=lambda n: points[n])
    front, best = [], math.inf
    for n in order:
        if points[n][1] < best:
            front.append(n)
            best = points[n][1]
    return front


#: The figures of a sweep: (file name, the x column, its axis label); max error is the y.
FIGURES = (("pareto", "broadcasts_mean", "broadcasts per follower (mean over the fleet)"),
           ("airtime", "airtime_use", "airtime use (share of the time a frame is on air)"))


def plot(table: pa.Table, keys: list[str], folder: Path, name: str = "pareto",
         x: str = "broadcasts_mean", xlabel: str = FIGURES[0][2]) -> list[Path]:
    """<name>.png and .svg: column ``x`` against max error, one point per case, and the
    Pareto front (less of x, smaller error); nothing where no case has both."""
    import matplotlib
    from matplotlib.figure import Figure

    data = table.to_pydict()
    ok = [n for n, e in enumerate(data["max_error_m"])
          if e is not None and data[x][n] is not None]
    if not ok:
        return []
    points = [(data[x][n], data["max_error_m"][n]) for n in ok]
    labels = [", ".join(f"{k.rsplit('.', 1)[-1]}={data[k][n]}" for k in keys) for n in ok]
    fig = Figure(figsize=(9.0, 6.0), layout="constrained")
    ax = fig.add_subplot()
    groups = sorted(set(labels))
    cmap = matplotlib.colormaps["tab10" if len(groups) <= 10 else "tab20"]
    for g, label in enumerate(groups):
        xs = [p[0] for p, lab in zip(points, labels, strict=True) if lab == label]
        ys = [p[1] for p, lab in zip(points, labels, strict=True) if lab == label]
        ax.scatter(xs, ys, color=cmap(g % cmap.N), s=30, label=label or "cases")
    front = pareto_front(points)
    ax.plot([points[n][0] for n in front], [points[n][1] for n in front], color="0.4", lw=1.0,
            drawstyle="steps-post",
            ls=":", label="Pareto front")
    steps = set(data["steps"])
    # as long as the paper's Simulation 2: its Table 1 is comparable
    if steps == {7500} and x == "broadcasts_mean":
        paper = summary_mod.PAPER_TABLE1_BROADCASTS
        bound = summary_mod.PAPER_ERROR_BOUND_M["sim2"]
        ax.scatter([sum(paper) / len(paper)], [bound], marker="*", s=220, color="k",
                   label=f"paper: Table 1 ({min(paper)}-{max(paper)}), bound {bound} m")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"max formation error after {summary_mod.SETTLE_S:g} s (m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="small", loc="best")
    ax.set_title(f"{data['scenario'][0]}: communication against accuracy "
                 f"({len(ok)} cases)")
    written = []
    for fmt in ("png", "svg"):
        path = folder / f"{name}.{fmt}"
        fig.savefig(path, dpi=110)
        written.append(path)
    return written


def main(argv=None) -> None:
    p = node.Parser(prog="python -m supervisor sweep", description=__doc__,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="smoke", help="shipped name or TOML path (default smoke)")
    p.add_argument("--set", dest="settings", action="append", default=[],
                   metavar="KEY=V1,V2,...", help="a scenario key and its values (repeatable: "
                   "the grid is every combination)")
    p.add_argument("--seeds", help="seeds, e.g. 0-4 or 0,3,7 (default: the scenario's)")
    p.add_argument("--duration", type=float, help="cut every case short (s)")
    p.add_argument("--out", type=Path, required=True, help="the sweep's folder (re-use it to "
                   "resume)")
    p.add_argument("--jobs", type=int, default=len(os.sched_getaffinity(0)),
                   help="cases at once on this machine (default: its cores)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="run the cases on this Dask distributed scheduler instead")
    args = p.parse_args(argv)
    if args.jobs < 1:
        p.error(f"--jobs must be >= 1, got {args.jobs}")
    try:
        seeds = parse_seeds(args.seeds) if args.seeds else None
        cases = grid(args.scenario, args.settings, seeds, args.duration)
        args.out.mkdir(parents=True, exist_ok=True)
        keys = list(cases[0]["params"])
        (args.out / "sweep.json").write_text(json.dumps(
            {"scenario": args.scenario, "set": args.settings, "seeds": args.seeds,
             "duration_s": args.duration, "cases": [c["id"] for c in cases]}, indent=2) + "\n")
        records = execute(cases, args.out, args.jobs, args.cluster)
    except (scenario.ScenarioError, SweepError) as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    except KeyboardInterrupt:
        p.exit(130, f"{p.prog}: interrupted; the cases done are kept in {args.out / 'cases'} "
                    f"(run the same command to resume)\n")
    table = write_tables(records, args.out)
    try:
        figures = [f for name, x, label in FIGURES
                   for f in plot(table, keys, args.out, name, x, label)]
    except ImportError:
        figures = []
        print("pareto plot skipped: needs matplotlib (pip install -e '.[report]')",
              file=sys.stderr)
    print(_text(table, keys))
    pngs = "".join(f", {f.name}" for f in figures if f.suffix == ".png")
    print(f"sweep folder: {args.out} (sweep.parquet, sweep.csv{pngs})")


def _text(table: pa.Table, keys: list[str]) -> str:
    data = table.to_pydict()
    head = [*keys, "seed", "broadcasts", "max err m", "rms err m", "settled s", "delivered",
            "late", "delay", "bytes", "airtime", "lost link", "wall s"]
    lines = []
    for n in range(table.num_rows):
        lines.append([*(str(data[k][n]) for k in keys), str(data["seed"][n]),
                      f"{data['broadcasts_mean'][n]:.1f}",
                      summary_mod.cell(data["max_error_m"][n], ".4f"),
                      summary_mod.cell(data["rms_error_m"][n], ".4f"),
                      summary_mod.cell(data["settle_time_s"][n], ".1f"),
                      summary_mod.cell(data["delivered_share"][n], ".1%"),
                      summary_mod.cell(data["late_share"][n], ".1%"),
                      summary_mod.cell(data["mean_delay_steps"][n], ".2f"),
                      summary_mod.cell(data["mean_packet_bytes"][n], ".0f"),
                      summary_mod.cell(data["airtime_use"][n], ".1%"),
                      str(data["lost_link_steps"][n]),
                      f"{data['wall_s'][n]:.1f}"])
    widths = [max(len(r[c]) for r in [head, *lines]) for c in range(len(head))]
    return "\n".join("  ".join(cell.rjust(w) for cell, w in zip(r, widths, strict=True))
                     for r in [head, *lines])


if __name__ == "__main__":
    main()
