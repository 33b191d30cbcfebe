"""``python -m supervisor margin``: how exactly the outer solvers know V, and the margin of rule
(20) that follows.

Rule (20) keeps the longest interval H whose cost V^H is not above V^1. Two solves of one
problem do not return the same V to the last digit: the solvers stop at a tolerance, from
whatever start they were given. A margin smaller than that spread decides on solver noise; a
margin much larger hides real differences. This command measures the spread:

1. runs the scenario in-process (the reference runner) to ``--at`` seconds, where the fleet is
   in formation;
2. takes the problem of every follower's last trigger (its measured pose, nu(-1), the leader's
   reference and the neighbour predictions it used) and solves its H = 1 and H = H_max variants
   ``--starts`` times with each solver (Gauss-Newton and ipopt): from the shifted plan (as the run
   did), from a cold start (nu(-1) held), and from the shifted plan with random moves added
   (``--kick`` times dnu_max, seeded);
3. prints per follower V^1, V^{H_max} - V^1 and the spread of each (max - min over all starts
   and both solvers), and the derived margin: SAFETY times the largest spread seen.

It is a measurement, not a test; ``--json`` keeps the numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from supervisor.reference import inprocess
from uuvsim import node, scenario, seeds
from vehicle.outer import OuterNmpc

#: The derived margin is this many times the largest spread of V measured.
SAFETY = 10.0


def spreads(controller, starts: int, kick: float, rng: np.random.Generator) -> dict:
    """Re-solves the last trigger problem of ``controller``; V^1, V^Hmax and their spreads."""
    problem = controller.last_problem
    eta, nu_prev, ref, nb_eta, plan = (problem.eta, problem.nu_prev, problem.ref,
                                       problem.neighbours, problem.plan)
    c = controller.config
    h_max = controller.h_max
    dnu_max = np.asarray(c.dnu_max)
    # the same starts for both solvers: the run's plan, a cold start, the plan kicked
    base = plan if plan is not None else np.tile(nu_prev, (c.horizon, 1))
    guesses = [plan, None] + [
        base + np.cumsum(rng.uniform(-1, 1, size=base.shape) * kick * dnu_max, axis=0)
        for _ in range(max(0, starts - 2))]
    values = {1: [], h_max: []}
    by_solver = {}
    for solver in ("gauss-newton", "ipopt"):
        mark = {h: len(v) for h, v in values.items()}
        cfg = dataclasses.replace(c, solver=solver)
        outer = OuterNmpc(cfg, controller.dt, controller.offset,
                          [controller.offsets[j] for j in controller.followers_heard],
                          h_max=h_max)
        for guess in guesses[:starts]:
            x0 = outer.initial_guess(eta, nu_prev, guess)
            for h in values:
                outer.forget()
                sol = outer.solve(h, eta, nu_prev, ref, nb_eta, x0)
                if sol.ok:
                    values[h].append(sol.cost)
        by_solver[solver] = max(float(np.ptp(v[mark[h]:])) if len(v) > mark[h] else 0.0
                                for h, v in values.items())
    v1, vh = np.array(values[1]), np.array(values[h_max])
    return {"v1": float(np.median(v1)), "v1_spread": float(np.ptp(v1)),
            "vh_minus_v1": float(np.median(vh) - np.median(v1)),
            "vh_spread": float(np.ptp(vh)), "spread_by_solver": by_solver,
            "solves": len(v1) + len(vh),
            "failed": 2 * 2 * starts - len(v1) - len(vh)}


def measure(sc, at_s: float, starts: int, kick: float) -> dict:
    controllers: dict = {}
    inprocess.run(scenario.with_overrides(sc, duration_s=at_s), controllers=controllers)
    rng = seeds.rng(sc.seed, seeds.MARGIN_STARTS)
    per = {i: spreads(ctrl, starts, kick, rng) for i, ctrl in sorted(controllers.items())
           if ctrl.last_problem is not None}
    largest = max(max(r["v1_spread"], r["vh_spread"]) for r in per.values())
    return {"scenario": sc.name, "at_s": at_s, "starts": starts, "kick": kick,
            "followers": per, "largest_spread": largest, "safety": SAFETY,
            "derived_margin": SAFETY * largest,
            "tolerance_in_use": {"abs": sc.controller.trigger_tolerance_abs,
                                 "rel": sc.controller.trigger_tolerance_rel}}


def main(argv=None) -> None:
    p = node.Parser(prog="python -m supervisor margin", description=__doc__,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="sim2")
    p.add_argument("--at", type=float, default=60.0, help="when to take the problems (s)")
    p.add_argument("--starts", type=int, default=6, help="starts per solver and variant")
    p.add_argument("--kick", type=float, default=0.5,
                   help="random moves added to the plan, in units of dnu_max")
    p.add_argument("--json", type=Path, help="write the numbers here")
    args = p.parse_args(argv)
    try:
        sc = scenario.load(args.scenario)
    except scenario.ScenarioError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    if not 0 < args.at < sc.duration_s:
        p.error(f"--at must be within the run (0 to {sc.duration_s} s)")
    if args.starts < 2:
        p.error("--starts must be >= 2 (the run's own start and a cold one)")
    result = measure(sc, args.at, args.starts, args.kick)
    print(f"{sc.name} at t = {args.at:g} s: V of each follower's last trigger problem, "
          f"{args.starts} starts x 2 solvers")
    print(f"{'UUV':>3} {'V^1':>11} {'spread':>9} {'V^Hmax-V^1':>11} {'spread':>9} "
          f"{'GN alone':>9} {'ipopt alone':>11} {'failed':>6}")
    for i, r in result["followers"].items():
        by = r["spread_by_solver"]
        print(f"{i:>3} {r['v1']:>11.4e} {r['v1_spread']:>9.1e} {r['vh_minus_v1']:>11.3e} "
              f"{r['vh_spread']:>9.1e} {by['gauss-newton']:>9.1e} {by['ipopt']:>11.1e} "
              f"{r['failed']:>6}")
    tol = result["tolerance_in_use"]
    print(f"largest spread {result['largest_spread']:.2e}; derived margin (x{SAFETY:g}) "
          f"{result['derived_margin']:.2e}; in use: abs {tol['abs']:g}, rel {tol['rel']:g}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
