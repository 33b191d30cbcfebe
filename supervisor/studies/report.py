"""``python -m supervisor report DIR``: the paper's figures, and Table 1, for any run folder.

Reads ``DIR/series.parquet``, ``DIR/summary.json`` and ``DIR/scenario.json`` (what every run
writes) and writes into ``DIR/report/``, each figure as PNG and SVG:

- ``trajectories``: the leader and every follower in 3D, depth downwards (paper Figs. 6, 11);
- ``position``, ``attitude``: x, y, z and theta, psi of each follower against its target slot
  eta_0 + Delta_i (Figs. 7-9, 12-14);
- ``error``: the formation error per follower, log scale, with the paper's bound (Figs. 10, 15);
- ``triggers``: the trigger instants and the interval H* each chose (Fig. 16); ``broadcasts``:
  broadcasts per follower beside the periodic count (Table 1);
- ``thrust``: tau against +-tau_max; ``disturbance``: the FESO estimate against the true
  disturbance; ``delays``: the histogram of the channel's delays;

and ``report.md``, which shows them with Table 1 and the run's facts, readable on its own.
Needs matplotlib (the ``report`` extra). A thin shell: it plots what the run wrote.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from supervisor.results import summary as summary_mod
from supervisor.results.colours import LEADER, colour
from uuvsim import node, scenario
from uuvsim.model import ETA_NAMES, TAU_NAMES
from uuvsim.scenario import LEADER_ID, Scenario

#: The figures, in the order report.md shows them: (file stem, caption).
FIGURES = (
    ("trajectories", "The leader's reference path and every follower's true path (NED, depth "
                     "down; paper Figs. 6 and 11)."),
    ("position", "Position of each follower (solid) against its target slot eta_0 + Delta_i "
                 "(dashed; paper Figs. 7-9 and 12-14)."),
    ("attitude", "Pitch and yaw of each follower (solid) against its target slot (dashed)."),
    ("error", "Formation error ||p_i - p_0 - Delta_i|| per follower, log scale, with the "
              "paper's bound after 30 s (paper Figs. 10 and 15)."),
    ("triggers", "Trigger instants and the interval H* each follower chose (paper Fig. 16)."),
    ("broadcasts", "Broadcasts per follower, self-triggered against periodic (paper Table 1)."),
    ("thrust", "Thrust and moments applied, against the bounds +-tau_max (dashed)."),
    ("disturbance", "The FESO's estimate (solid) against the true lumped disturbance the "
                    "nominal model misses (dashed), per degree of freedom."),
    ("delays", "Delays of the packets the channel delivered (steps), against T_max."),
    ("trigger_margin", "Rule (20) after 30 s: V^{H_max} - V^1 and V^{H*} - V^1 at every trigger "
                       "(symmetric log scale), against the margin under which a cost counts as "
                       "not above V^1 (trigger_tolerance_*)."),
)
FORMATS = ("png", "svg")
#: Figure width (in) and the height of one row of subplots (in); PNG resolution.
WIDTH_IN, ROW_IN, DPI = 10.0, 2.2, 110
_UNITS = {"x": "m", "y": "m", "z": "m", "theta": "rad", "psi": "rad", "tau_u": "N",
          "tau_v": "N", "tau_w": "N", "tau_q": "N m", "tau_r": "N m"}


#: The columns of series.parquet the figures use beside the pose, thrust and FESO ones.
REQUIRED_COLUMNS = frozenset({"step", "t_s", "follower", "error_m", "triggered", "interval",
                              "delay_steps", "cost_v1", "cost_chosen", "cost_hmax"})


class ReportError(Exception):
    """A run folder that cannot be reported on; the message says what is missing."""


def _rgb(i: int) -> tuple[float, float, float]:
    return tuple(c / 255.0 for c in (LEADER if i == LEADER_ID else colour(i)))


class Run:
    """A run folder's data: per node (0 the leader), its columns as numpy arrays."""

    def __init__(self, folder: Path, scenario_path: Path | None = None):
        self.folder = Path(folder)
        for name in ("series.parquet", "summary.json"):
            if not (self.folder / name).is_file():
                raise ReportError(f"{self.folder}: no {name} (not a run folder, or a run that "
                                  f"did not finish)")
        scenario_path = scenario_path or self.folder / "scenario.json"
        if not Path(scenario_path).is_file():
            raise ReportError(f"{self.folder}: no scenario.json (a run of an older version): "
                              f"name its scenario with --scenario")
        try:
            self.summary = summary_mod.read(self.folder).to_dict()
            self.scenario: Scenario = scenario.load(str(scenario_path))
            table = pq.read_table(self.folder / "series.parquet")
        except (ValueError, OSError, scenario.ScenarioError) as err:
            raise ReportError(f"{self.folder}: cannot read the run: {err}") from None
        self.ids = tuple(int(i) for i in self.summary["followers"])
        if set(self.ids) != set(self.scenario.follower_ids):
            raise ReportError(f"{self.folder}: the summary's followers {list(self.ids)} are not "
                              f"the scenario's {list(self.scenario.follower_ids)}")
        missing = sorted(REQUIRED_COLUMNS - set(table.column_names))
        if missing:
            raise ReportError(f"{self.folder}: series.parquet has no {', '.join(missing)} (a run "
                              f"of an older version): run the scenario again")
        node_ids = table["follower"].to_numpy()
        self.rows: dict[int, dict[str, np.ndarray]] = {}
        self.delays: list[int] = []
        for i in (LEADER_ID, *self.ids):
            part = table.filter(node_ids == i)
            self.rows[i] = {name: _numbers(part[name]) for name in part.column_names
                            if name not in ("received_from", "delay_steps")}
            if i != LEADER_ID:
                self.delays += [d for ds in part["delay_steps"].to_pylist() for d in ds]
        self.t = self.rows[LEADER_ID]["t_s"]

    def floats(self, i: int, name: str) -> np.ndarray:
        """Column ``name`` of node i as floats (NaN where the run has no value)."""
        return self.rows[i][name].astype(float)

    def slot(self, i: int, name: str) -> np.ndarray:
        """Component ``name`` of follower i's target eta_0 + Delta_i over the run."""
        n = ETA_NAMES.index(name)
        return self.floats(LEADER_ID, name) + self.scenario.follower(i).offset[n]

    def bound_m(self) -> float:
        """The error bound drawn: the paper's for its scenarios, else the settle threshold."""
        return summary_mod.PAPER_ERROR_BOUND_M.get(self.scenario.name,
                                                   summary_mod.SETTLED_BELOW_M)


def _numbers(col: pa.ChunkedArray) -> np.ndarray:
    """A column as numpy: a flag as bool (null: False, no command applied), a number as float
    with NaN for null when it has nulls."""
    if pa.types.is_boolean(col.type):
        return pc.fill_null(col, False).to_numpy(zero_copy_only=False)
    if col.null_count:
        col = col.cast(pa.float64())
    return col.to_numpy(zero_copy_only=False)


def _figure(rows: int, cols: int = 1, **kw):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_IN, max(3.0, ROW_IN * rows)), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False, **kw)
    return fig, axes


def fig_trajectories(run: Run):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_IN, 7.5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    for i in (LEADER_ID, *run.ids):
        x, y, z = (run.floats(i, n) for n in ("x", "y", "z"))
        label = "leader (reference)" if i == LEADER_ID else f"UUV{i}"
        ax.plot(x, y, z, color=_rgb(i), lw=2.0 if i == LEADER_ID else 1.2,
                ls="--" if i == LEADER_ID else "-", label=label)
        ax.scatter([x[0]], [y[0]], [z[0]], color=_rgb(i), s=18)
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("z depth (m)")
    ax.invert_zaxis()
    ax.legend(loc="upper left", fontsize="small")
    ax.set_title(f"{run.scenario.name}: trajectories (dots: start)")
    return fig


def _against_slot(run: Run, names: tuple[str, ...], title: str):
    fig, axes = _figure(len(names))
    for ax, name in zip(axes[:, 0], names, strict=True):
        for i in run.ids:
            ax.plot(run.t, run.floats(i, name), color=_rgb(i), lw=1.2, label=f"UUV{i}")
            ax.plot(run.t, run.slot(i, name), color=_rgb(i), lw=0.9, ls="--")
        ax.set_ylabel(f"{name} ({_UNITS[name]})")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small", ncols=len(run.ids))
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("t (s)")
    return fig


def fig_position(run: Run):
    return _against_slot(run, ("x", "y", "z"), "Position against the target slot (dashed)")


def fig_attitude(run: Run):
    return _against_slot(run, ("theta", "psi"), "Attitude against the target slot (dashed)")


def fig_error(run: Run):
    fig, axes = _figure(1)
    ax = axes[0, 0]
    floor = 1e-6
    for i in run.ids:
        ax.semilogy(run.t, np.maximum(run.floats(i, "error_m"), floor), color=_rgb(i), lw=1.1,
                    label=f"UUV{i}")
    bound = run.bound_m()
    after = run.t >= summary_mod.SETTLE_S - 1e-9
    if after.any():
        ax.plot(run.t[after], np.full(after.sum(), bound), color="k", ls="--", lw=1.0,
                label=f"bound {bound:g} m after {summary_mod.SETTLE_S:g} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("formation error (m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize="small")
    ax.set_title("Formation error (position part of eq. 3)")
    return fig


def fig_triggers(run: Run):
    fig, axes = _figure(len(run.ids), sharex=True)
    h_max = run.scenario.controller.h_max
    for ax, i in zip(axes[:, 0], run.ids, strict=True):
        hit = run.rows[i]["triggered"]
        interval = run.floats(i, "interval")
        ax.vlines(run.t[hit], 0, interval[hit], color=_rgb(i), lw=0.8)
        ax.plot(run.t[hit], interval[hit], "o", color=_rgb(i), ms=2.5)
        n = int(hit.sum())
        ax.set_ylim(0, h_max + 0.8)
        ax.set_ylabel(f"UUV{i} H*")
        ax.text(0.99, 0.9, f"{n} broadcasts of {len(run.t)} steps", transform=ax.transAxes,
                ha="right", va="top", fontsize="small",
                bbox={"facecolor": "white", "alpha": 0.85, "linewidth": 0})
        ax.grid(alpha=0.3)
    axes[0, 0].set_title("Trigger instants and the chosen interval H* (steps)")
    axes[-1, 0].set_xlabel("t (s)")
    return fig


def fig_broadcasts(run: Run):
    fig, axes = _figure(1)
    ax = axes[0, 0]
    x = np.arange(len(run.ids))
    followers = run.summary["followers"]
    sent = [followers[str(i)]["broadcasts"] for i in run.ids]
    periodic = run.summary["steps"]
    ax.bar(x - 0.2, [periodic] * len(x), 0.4, color="0.75", label="periodic (1 per step)")
    ax.bar(x + 0.2, sent, 0.4, color=[_rgb(i) for i in run.ids], label="self-triggered")
    for xi, n in zip(x, sent, strict=True):
        ax.text(xi + 0.2, n, str(n), ha="center", va="bottom", fontsize="small")
    ax.set_xticks(x, [f"UUV{i}" for i in run.ids])
    ax.set_ylabel("broadcasts")
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title("Communication: broadcasts per follower (paper Table 1)")
    return fig


def fig_thrust(run: Run):
    fig, axes = _figure(len(TAU_NAMES), sharex=True)
    tau_max = run.scenario.controller.tau_max
    for n, (ax, name) in enumerate(zip(axes[:, 0], TAU_NAMES, strict=True)):
        for i in run.ids:
            ax.plot(run.t, run.floats(i, name), color=_rgb(i), lw=0.9, label=f"UUV{i}")
        for sign in (1, -1):
            ax.axhline(sign * tau_max[n], color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{name} ({_UNITS[name]})")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize="small", ncols=len(run.ids))
    axes[0, 0].set_title("Thrust against +-tau_max")
    axes[-1, 0].set_xlabel("t (s)")
    return fig


def fig_disturbance(run: Run):
    fig, axes = _figure(len(TAU_NAMES), len(run.ids), sharex=True)
    for col, i in enumerate(run.ids):
        for row, name in enumerate(TAU_NAMES):
            dof = name.removeprefix("tau_")
            ax = axes[row, col]
            ax.plot(run.t, run.floats(i, f"disturbance_{name}"), color="0.3", ls="--", lw=0.9,
                    label="true")
            ax.plot(run.t, run.floats(i, f"feso_{name}"), color=_rgb(i), lw=0.9,
                    label="FESO")
            if col == 0:
                ax.set_ylabel(f"d_{dof} ({_UNITS[name]})")
            ax.grid(alpha=0.3)
        axes[0, col].set_title(f"UUV{i}")
        axes[-1, col].set_xlabel("t (s)")
    axes[0, 0].legend(loc="best", fontsize="x-small")
    return fig


def fig_delays(run: Run):
    fig, axes = _figure(1)
    ax = axes[0, 0]
    t_max = run.scenario.channel.t_max
    top = max([t_max, *run.delays]) + 1
    counts = np.bincount(np.asarray(run.delays, dtype=int), minlength=top + 1)
    ax.bar(np.arange(len(counts)), counts, 0.8, color=(0.3, 0.5, 0.8))
    ax.axvline(t_max + 0.5, color="k", ls="--", lw=0.9, label=f"T_max = {t_max}")
    ax.set_xlabel("delay on arrival (steps)")
    ax.set_ylabel("packets delivered")
    ax.set_xticks(np.arange(len(counts)))
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title(f"Channel delays: {len(run.delays)} packets delivered")
    return fig


def margin_stats(run: Run) -> dict:
    """Rule (20) at the triggers after SETTLE_S, over the fleet: the gaps and the decisions the
    margin made (an H* whose V^{H*} is above V^1, accepted only because it is within it)."""
    c = run.scenario.controller
    settle = run.t >= summary_mod.SETTLE_S - 1e-9
    v1, chosen, hmax = [], [], []
    for i in run.ids:
        hit = run.rows[i]["triggered"] & settle
        v1.append(run.floats(i, "cost_v1")[hit])
        chosen.append(run.floats(i, "cost_chosen")[hit])
        hmax.append(run.floats(i, "cost_hmax")[hit])
    v1, chosen, hmax = (np.concatenate(x) if x else np.zeros(0) for x in (v1, chosen, hmax))
    margin = c.trigger_tolerance_abs + c.trigger_tolerance_rel * np.abs(v1)
    gap_chosen, gap_hmax = chosen - v1, hmax - v1
    solved = np.isfinite(gap_hmax)
    return {"triggers": int(v1.size), "v1": v1, "gap_chosen": gap_chosen,
            "gap_hmax": gap_hmax[solved], "margin": margin,
            "inside_margin": int(np.sum((gap_chosen > 0) & (gap_chosen <= margin))),
            "hmax_rejected": int(np.sum(gap_hmax[solved] > margin[solved]))}


def fig_trigger_margin(run: Run):
    fig, axes = _figure(1)
    ax = axes[0, 0]
    m = margin_stats(run)
    if m["triggers"]:
        scale = float(np.median(np.abs(m["gap_hmax"]))) if m["gap_hmax"].size else 1e-6
        ax.set_xscale("symlog", linthresh=max(scale / 10, 1e-12))
        data = [d for d in (m["gap_hmax"], m["gap_chosen"]) if d.size]
        lo, hi = min(d.min() for d in data), max(d.max() for d in data)
        edges = _symlog_edges(lo, hi, max(scale / 10, 1e-12))
        ax.hist(m["gap_hmax"], bins=edges, color=(0.3, 0.5, 0.8), alpha=0.7,
                label=r"$V^{H_\max} - V^1$")
        ax.hist(m["gap_chosen"], bins=edges, histtype="step", color="k", lw=1.2,
                label=r"$V^{H^*} - V^1$ (the variant kept)")
        margin = float(np.median(m["margin"]))
        ax.axvline(margin, color=(0.8, 0.2, 0.2), ls="--",
                   label=f"margin (median over triggers) {margin:.1e}")
        ax.axvline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("cost difference")
    ax.set_ylabel("triggers")
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title(f"Rule (20) after {summary_mod.SETTLE_S:g} s: {m['triggers']} triggers, "
                 f"{m['inside_margin']} decided inside the margin, H_max rejected "
                 f"{m['hmax_rejected']} times")
    return fig


def _symlog_edges(lo: float, hi: float, linthresh: float, per_decade: int = 6) -> np.ndarray:
    """Histogram edges even on a symmetric log axis, covering [lo, hi]."""
    def side(top: float) -> np.ndarray:
        if top <= linthresh:
            return np.zeros(0)
        n = max(1, int(np.ceil(np.log10(top / linthresh) * per_decade)))
        return np.logspace(np.log10(linthresh), np.log10(top) + 1e-9, n + 1)
    neg, pos = side(-lo if lo < 0 else 0.0), side(hi if hi > 0 else 0.0)
    inner = np.linspace(-linthresh, linthresh, 5)
    return np.unique(np.concatenate([-neg[::-1], inner, pos]))


_MAKERS = {"trajectories": fig_trajectories, "position": fig_position,
           "attitude": fig_attitude, "error": fig_error, "triggers": fig_triggers,
           "broadcasts": fig_broadcasts, "thrust": fig_thrust,
           "disturbance": fig_disturbance, "delays": fig_delays,
           "trigger_margin": fig_trigger_margin}


def _channel_model(c) -> str:
    """The scenario's link model in a few words."""
    if c.model == "uniform":
        return (f"uniform delays {c.min_delay}..{c.t_max} steps, loss {c.loss:g}, "
                f"{c.packet} packets")
    a = c.acoustic
    return (f"acoustic, {a.mac}, {a.bit_rate:g} bit/s at {a.frequency_khz:g} kHz, "
            f"{c.packet} packets, T_max {c.t_max} steps, loss {c.loss:g}")


def markdown(run: Run) -> str:
    """report.md: the run's facts, Table 1 and the figures."""
    s, sc = run.summary, run.scenario
    f = s["followers"]
    head = "| |" + "".join(f" UUV{i} |" for i in run.ids)
    rule = "|---|" + "---:|" * len(run.ids)

    def row(label, values):
        return f"| {label} |" + "".join(f" {v} |" for v in values)

    ids = [str(i) for i in run.ids]
    table = [head, rule,
             row("Periodic (1 per step)", [s["steps"]] * len(ids)),
             row("Self-triggered", [f[i]["broadcasts"] for i in ids]),
             row(f"max error t >= {summary_mod.SETTLE_S:g} s (m)",
                 [summary_mod.cell(f[i]["max_error_after_30s_m"], ".4f") for i in ids]),
             row(f"RMS error t >= {summary_mod.SETTLE_S:g} s (m)",
                 [summary_mod.cell(f[i]["rms_error_after_30s_m"], ".4f") for i in ids]),
             row(f"settled (< {summary_mod.SETTLED_BELOW_M:g} m) at (s)",
                 [summary_mod.cell(f[i]["settle_time_s"], ".1f") for i in ids]),
             row("solver fallbacks", [f[i]["solver_fallbacks"] for i in ids]),
             row("outer budget hits", [f[i].get("outer_budget_hits", 0) for i in ids]),
             row("outer iterations", [f[i].get("outer_iterations", 0) for i in ids]),
             row("silent steps", [f[i].get("silent_steps", 0) for i in ids])]
    ch = s["channel"]
    lines = [
        f"# Run report: {sc.name}",
        "",
        f"{sc.description}",
        "",
        f"- run folder: `{run.folder}`; mode {s['mode']}, seed {s['seed']}",
        f"- {s['steps']} steps of {s['dt_s']} s ({s['steps'] * s['dt_s']:g} s simulated) in "
        f"{s['wall_time_s']} s wall (x{s['realtime_factor']} real time)",
        f"- controller: N = {sc.controller.horizon}, H_max = {sc.controller.h_max}, hbar = "
        f"{sc.controller.hbar:g}, trigger {sc.controller.trigger}, solver "
        f"{sc.controller.solver}; channel: {_channel_model(sc.channel)}",
        f"- channel: {summary_mod.channel_text(ch)}",
        f"- faults carried out: {len(s.get('faults', []))}",
        f"- trajectory hash: `{s['trajectory_sha256']}`",
        "",
        "## Table 1: communication and accuracy",
        "",
        *table,
        "",
        _margin_text(run),
        "",
    ]
    for stem, caption in FIGURES:
        title = stem.capitalize()
        lines += [f"## {title}", "", caption, "", f"![{title}]({stem}.png)", ""]
    return "\n".join(lines)


def _margin_text(run: Run) -> str:
    m = margin_stats(run)
    if not m["triggers"]:
        return f"Rule (20): no triggers after {summary_mod.SETTLE_S:g} s."
    q = np.percentile(m["gap_hmax"], [10, 50, 90]) if m["gap_hmax"].size else [np.nan] * 3
    c = run.scenario.controller
    return (f"Rule (20) after {summary_mod.SETTLE_S:g} s: {m['triggers']} triggers; V^1 median "
            f"{np.median(m['v1']):.2e}; V^{{H_max}} - V^1 at the 10/50/90th percentiles "
            f"{q[0]:.2e} / {q[1]:.2e} / {q[2]:.2e}; margin abs {c.trigger_tolerance_abs:g} + "
            f"rel {c.trigger_tolerance_rel:g} |V^1|; H* accepted only inside the margin "
            f"{m['inside_margin']} times ({100 * m['inside_margin'] / m['triggers']:.1f} %), "
            f"H_max rejected {m['hmax_rejected']} times.")


def write(run: Run, out: Path | None = None) -> list[Path]:
    """Writes every figure (PNG and SVG) and report.md into ``out`` (default DIR/report)."""
    out = Path(out) if out is not None else run.folder / "report"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, _ in FIGURES:
        fig = _MAKERS[stem](run)
        for fmt in FORMATS:
            path = out / f"{stem}.{fmt}"
            fig.savefig(path, dpi=DPI)
            written.append(path)
    md = out / "report.md"
    md.write_text(markdown(run) + "\n", encoding="utf-8")
    written.append(md)
    return written


def main(argv=None) -> None:
    p = node.Parser(prog="python -m supervisor report", description=__doc__,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", type=Path, help="a run folder (written by supervisor up)")
    p.add_argument("--out", type=Path, help="where to write (default FOLDER/report)")
    p.add_argument("--scenario", type=Path,
                   help="the run's scenario, for a folder without scenario.json")
    args = p.parse_args(argv)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        p.exit(2, f"{p.prog}: error: needs matplotlib: pip install -e '.[report]'\n")
    try:
        run = Run(args.folder, args.scenario)
        written = write(run, args.out)
    except ReportError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    print(f"wrote {len(written)} files into {written[-1].parent} "
          f"(open {written[-1]})")


if __name__ == "__main__":
    main()
