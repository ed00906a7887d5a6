"""Simulator speed: plant-only real-time factor at the production step, cost of one model evaluation,
and the whole simulator core (site fields and sensors included) for context.

Usage: python bench/sim_speed.py [--seconds 60] [--repeats 5]
Prints its figures; the last line is one JSON object. Goal (issue 2): plant-only >= 200x real time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IPX, N_PLANT_X, build_plant, nominal_q, nominal_w
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import load_scenario


def plant_rtf(actuator: str, *, sim_s: float, repeats: int) -> tuple[float, float]:
    """Best-of-repeats real-time factor and the microseconds per integration step."""
    p = default_params()
    plant = build_plant(p, actuator=actuator)  # production: RK4, 2 ms, 5 steps per call (10 ms tick)
    step = Evaluator(plant.step)
    x0 = np.zeros(N_PLANT_X)
    x0[IPX["vx_mps"]] = x0[IPX["drive_speed_mps"]] = 1.0
    u = np.array([0.3, 1.0])
    w, q = nominal_w(0.8), nominal_q(p)
    ticks = round(sim_s / (plant.dt_s * plant.substeps))
    rtfs = []
    for _ in range(repeats):
        x = x0.copy()
        t0 = time.perf_counter()
        for _ in range(ticks):
            xn, _ = step(x, u, w, q)
            x[:] = xn
        wall = time.perf_counter() - t0
        rtfs.append(sim_s / wall)
        assert np.all(np.isfinite(x))
    best = max(rtfs)
    return best, 1e6 * (sim_s / best) / (ticks * plant.substeps)


def model_eval_us(actuator: str, *, n: int = 20000) -> float:
    p = default_params()
    ode = Evaluator(build_plant(p, actuator=actuator).ode)
    x = np.zeros(N_PLANT_X)
    x[IPX["vx_mps"]] = x[IPX["drive_speed_mps"]] = 1.0
    u, w, q = np.array([0.3, 1.0]), nominal_w(0.8), nominal_q(p)
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            ode(x, u, w, q)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def core_rtf(*, sim_s: float, repeats: int) -> float:
    sc = load_scenario("mu_step")
    rtfs = []
    for _ in range(repeats):
        sim = SimCore(sc)
        t0 = time.perf_counter()
        while sim.t_s < sim_s:
            sim.step(Command(0.0, 1.0))
        rtfs.append(sim_s / (time.perf_counter() - t0))
    return statistics.median(rtfs)


def readme_text(fig: dict[str, float]) -> str:
    """The README's figures of a run (generated from its JSON; a test keeps them equal)."""
    goal = fig["real_time_factor"] >= 200.0
    return (
        f"Plant only: **S1 {fig['plant_rtf_S1']:.0f}×, S2 {fig['plant_rtf_S2']:.0f}× real time** "
        f"({fig['rk4_step_us_S1']:.1f} / {fig['rk4_step_us_S2']:.1f} µs per RK4 step, {fig['model_eval_us_S1']:.1f} / "
        f"{fig['model_eval_us_S2']:.1f} µs per plant ODE evaluation); the whole simulator core with site fields and "
        f"sensors {fig['core_rtf_mu_step']:.0f}× (`mu_step`). Goal ≥ 200×: {'met' if goal else '**not met**'}."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    out: dict[str, float] = {}
    for act in ("S1", "S2"):
        rtf, us_step = plant_rtf(act, sim_s=a.seconds, repeats=a.repeats)
        ev = model_eval_us(act)
        print(f"plant {act}: {rtf:7.1f} x real time (RK4 2 ms, 5 steps per call), {us_step:.2f} us per RK4 step")
        print(f"plant {act}: one model evaluation (full plant ODE) {ev:.2f} us")
        out[f"plant_rtf_{act}"] = round(rtf, 1)
        out[f"rk4_step_us_{act}"] = round(us_step, 3)
        out[f"model_eval_us_{act}"] = round(ev, 3)
    core = core_rtf(sim_s=min(a.seconds, 30.0), repeats=max(1, a.repeats // 2))
    print(f"simulator core (mu_step: site fields + sensors + plant): {core:.1f} x real time")
    out["core_rtf_mu_step"] = round(core, 1)
    out["real_time_factor"] = min(out["plant_rtf_S1"], out["plant_rtf_S2"])
    print(json.dumps(out))


if __name__ == "__main__":
    main()
