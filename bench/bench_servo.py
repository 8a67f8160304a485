"""Benchmark: integrating the stiff servo plant, exact ZOH (expm) vs explicit RK45 vs implicit Radau.

State machine: for every stiffness ratio tau_m / tau_e in 1e2..1e8 (the inductance L is varied,
everything else is the default MotorConfig), the production `MotorServo` runs a closed-loop move
to 10 deg for K ticks at 1 kHz; its voltage sequence V_k is recorded. Each method then integrates
the plant open-loop under that same piecewise-constant input, tick by tick (the input jumps at every
tick, so an ODE solver restarts there):
- ours: the production servo itself (x_(k+1) = Ad x_k + Bd V_k, Ad/Bd from scipy expm, cached);
- RK45 (explicit, scipy solve_ivp) at rtol 1e-3, 1e-6, 1e-9 (atol = 1e-3 rtol);
- Radau (implicit) at rtol 1e-6, and Radau at rtol 1e-12 (ratios 1e2, 1e5, 1e8) as an independent
  cross-check of the reference.
Reference: the exact discrete solution computed in mpmath at 40 digits (expm of the augmented
matrix, then the recursion), never used in production. Error: max |theta_out - theta_ref| over the
ticks computed, in degrees at the output shaft; ODE runs start mid-move (tick START) from the
reference state, so that a budget-limited run still covers motion. Cost: wall time per simulated
second. Runs whose
predicted cost exceeds the budget are skipped; steps of RK45 grow in proportion to the stiffness.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from figures import figure, save  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from sim.clock import SimClock  # noqa: E402
from sim.config import MotorConfig  # noqa: E402
from sim.dynamics_plant import PlantParams, discretise  # noqa: E402
from sim.motor import MotorServo, deg_to_pulses  # noqa: E402

RATIOS = [1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]
TICKS = 200  # 0.2 s of the move: acceleration, cruise and the approach
START = 80  # ODE runs start here (mid-move) from the reference state
BUDGET_S = 0.5  # wall time allowed per (method, ratio) run
SKIP_S = 6.0  # skip a run predicted to take longer than this for a single tick


def _config(ratio: float) -> MotorConfig:
    base = MotorConfig()
    p = PlantParams(base.inductance_h, base.resistance_ohm, base.kt_nm_per_a, base.ke_v_s_per_rad,
                    base.inertia_kg_m2, base.friction_nm_s)
    tau_m = p.mechanical_time_constant_s()
    return base.model_copy(update={"inductance_h": tau_m * base.resistance_ohm / ratio})


def _params(m: MotorConfig) -> PlantParams:
    return PlantParams(m.inductance_h, m.resistance_ohm, m.kt_nm_per_a, m.ke_v_s_per_rad, m.inertia_kg_m2,
                       m.friction_nm_s)


def closed_loop(m: MotorConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """(V_k, motor angle theta_k after each tick, wall seconds) of the production servo."""
    clock = SimClock()
    servo = MotorServo(m, clock, profile_velocity_deg_s=60.0, profile_acceleration_deg_s2=600.0)
    servo.set_torque(True)
    servo.set_goal_pulses(deg_to_pulses(10.0))
    h = 1.0 / m.control_hz
    volts, theta = [], []
    t0 = time.perf_counter()
    for _ in range(TICKS):
        clock.sleep(h)
        volts.append(servo.pwm() * m.supply_v / 885.0)
        theta.append(servo.state()[2])
    return np.array(volts), np.array(theta), time.perf_counter() - t0


def production_speed(m: MotorConfig, sim_seconds: float = 2.0) -> float:
    """Wall seconds per simulated second of the production servo on a 45 deg move (a query every 10 ms)."""
    clock = SimClock()
    servo = MotorServo(m, clock)
    servo.set_torque(True)
    servo.set_goal_pulses(deg_to_pulses(45.0))
    t0 = time.perf_counter()
    while clock.now() < sim_seconds:
        clock.sleep(0.01)
        servo.present_pulses()
    return (time.perf_counter() - t0) / sim_seconds


def mp_reference(m: MotorConfig, volts: np.ndarray) -> np.ndarray:
    """Exact ZOH recursion at 40 digits (mpmath): state [i, omega, theta] after each tick (K x 3)."""
    import mpmath as mp

    mp.mp.dps = 40
    L, R, Kt, Ke = (mp.mpf(v) for v in (m.inductance_h, m.resistance_ohm, m.kt_nm_per_a, m.ke_v_s_per_rad))
    J, b, h = mp.mpf(m.inertia_kg_m2), mp.mpf(m.friction_nm_s), mp.mpf(1) / mp.mpf(m.control_hz)
    M = mp.matrix([[-R / L * h, -Ke / L * h, 0, h / L], [Kt / J * h, -b / J * h, 0, 0], [0, h, 0, 0],
                   [0, 0, 0, 0]])
    E = mp.expm(M)
    x = mp.matrix([0, 0, 0, 1])
    out = []
    for v in volts:
        x[3] = mp.mpf(float(v))
        x = E * x
        out.append([float(x[0]), float(x[1]), float(x[2])])
    return np.array(out)


def ode_run(m: MotorConfig, volts: np.ndarray, x0: np.ndarray, method: str, rtol: float,
            budget_s: float = BUDGET_S) -> tuple[np.ndarray, int, float, int]:
    """From state x0, under `volts`: (theta after each computed tick, ticks, wall seconds, f-evals)."""
    A, B = _params(m).matrices()
    h = 1.0 / m.control_hz
    x = np.array(x0, dtype=float)
    thetas, nfev = [], 0
    t0 = time.perf_counter()
    for v in volts:
        extra = {} if method == "RK45" else {"jac": A}
        sol = solve_ivp(lambda t, y, v=v: A @ y + B * v, (0.0, h), x, method=method, rtol=rtol,
                        atol=rtol * 1e-3, **extra)
        x = sol.y[:, -1]
        nfev += sol.nfev
        thetas.append(x[2])
        if time.perf_counter() - t0 > budget_s:
            break
    return np.array(thetas), len(thetas), time.perf_counter() - t0, nfev


def main() -> tuple[str, list[dict]]:
    rows = []
    rk_tick_cost: dict[float, tuple[float, float]] = {}  # rtol -> (ratio, wall s per tick)
    deg = math.degrees(1.0)
    t_setup = []
    closed_loop(_config(RATIOS[0]))  # warm up (imports, caches) before timing
    for ratio in RATIOS:
        m = _config(ratio)
        n = m.gear_ratio
        t = time.perf_counter()
        discretise.cache_clear()
        discretise(_params(m), 1.0 / m.control_hz)
        t_setup.append(time.perf_counter() - t)
        volts, theta_ours, wall_ours = closed_loop(m)
        wall_ours = min(wall_ours, closed_loop(m)[2], closed_loop(m)[2])  # best of 3: a loaded machine
        ref_x = mp_reference(m, volts)
        ref = ref_x[:, 2]
        err = np.max(np.abs(theta_ours - ref)) / n * deg
        rows.append((ratio, "expm ZOH (ours, production servo)", "exact", TICKS, "-",
                     wall_ours / (TICKS / 1000), err, err))
        runs = (("RK45", 1e-3), ("RK45", 1e-6), ("RK45", 1e-9), ("Radau", 1e-6), ("Radau", 1e-12))
        for method, rtol in runs:
            if rtol == 1e-12 and ratio not in (1e2, 1e5, 1e8):
                continue  # the independent cross-check of the reference, at three ratios
            key = (method, rtol)
            if method == "RK45" and key in rk_tick_cost:
                prev_ratio, per_tick = rk_tick_cost[key]
                predicted = per_tick * ratio / prev_ratio
                if predicted > SKIP_S:
                    rows.append((ratio, method, f"{rtol:g}", 0, "-", predicted * 1000, math.nan,
                                 math.nan))
                    continue
            # start mid-move from the exact state, so that a budget-limited run still sees motion
            th, k, wall, nfev = ode_run(m, volts[START:], ref_x[START - 1], method, rtol)
            if method == "RK45":
                rk_tick_cost[key] = (ratio, wall / k)
            e = np.max(np.abs(th - ref[START: START + k])) / n * deg
            e_ours = np.max(np.abs(theta_ours[START: START + k] - ref[START: START + k])) / n * deg
            rows.append((ratio, method, f"{rtol:g}", k, f"{nfev / k:.0f}", wall / (k / 1000), e, e_ours))
    prod = min(production_speed(MotorConfig()) for _ in range(3))

    lines = [
        "## Servo plant integration: error against run time (bench_servo)",
        "",
        "DC motor (default `MotorConfig`: R 8 ohm, Kt = Ke = 0.01, J 5e-7 kg m^2, gear 353.5) under the",
        "Dynamixel-like P controller at 1 kHz; the inductance L sets the stiffness ratio tau_m/tau_e.",
        f"Each run integrates the same recorded voltage sequence ({TICKS} ticks = {TICKS / 1000:g} s of a",
        "10 deg move) tick by tick. Reference: exact ZOH recursion in mpmath (40 digits). Error: max",
        "|theta_out - theta_ref| at the output shaft. Cost: wall seconds per simulated second",
        f"(extrapolated when a run hit its {BUDGET_S:g} s budget; 'skipped' rows are predicted from the",
        "previous ratio, as RK45's step count grows in proportion to the stiffness). The ODE runs start",
        f"at tick {START} (mid-move) from the reference state; 'ours, same ticks' is the production",
        "servo's error (accumulated from tick 0) on the ticks that run covered. Timings were taken on a",
        "shared, loaded machine (load average above the core count): compare orders of magnitude.",
        "",
        "| stiffness | method | rtol | ticks run | f-evals / tick | wall s / sim s | max error (deg) "
        "| ours, same ticks |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for ratio, method, rtol, k, nfev, cost, err, err_ours in rows:
        err_s = "skipped" if math.isnan(err) else f"{err:.2e}"
        ours_s = "-" if math.isnan(err_ours) else f"{err_ours:.2e}"
        cost_s = f"{cost:.3g}" + (" (predicted)" if k == 0 else "")
        lines.append(f"| {ratio:.0e} | {method} | {rtol} | {k} | {nfev} | {cost_s} | {err_s} | {ours_s} |")
    lines += [
        "",
        f"expm setup (augmented 4x4 matrix exponential, once per configuration, cached): "
        f"{1e3 * min(t_setup):.2f}-{1e3 * max(t_setup):.2f} ms.",
        f"Production servo on a 45 deg move with a query every 10 ms: {1e3 * prod:.1f} ms wall per "
        "simulated second (idle ticks are skipped once the servo is at rest).",
        "",
        "Reading: the exact discretisation costs the same at every stiffness and its error is float",
        "rounding, amplified by expm's scaling and squaring (about 2^s eps with s = log2 ||A h||, so it",
        "grows with the stiffness: about 1e-9 deg at 1e8, i.e. 1e-8 of an encoder pulse); explicit RK45",
        "is stability-limited, so its evaluations per tick grow in proportion to",
        "the stiffness ratio whatever the tolerance; implicit Radau stays stable but costs far more per",
        "simulated second than one 3x3 multiply per tick.",
    ]
    ours = [r for r in rows if r[1].startswith("expm")]
    rk = [r for r in rows if r[1] == "RK45" and r[2] == "1e-06" and r[3] > 0]
    figs = [
        figure("exact ZOH integrator cost", (min(r[5] for r in ours), max(r[5] for r in ours)), "s/s",
               f"wall seconds per simulated second of the production servo plant, stiffness ratio "
               f"{RATIOS[0]:g} to {RATIOS[-1]:g}, best of 3"),
        figure("exact ZOH integrator error", max(r[6] for r in ours), "deg",
               "max |theta - mpmath reference (40 digits)| at the output shaft over every stiffness ratio"),
        figure("RK45 (rtol 1e-6) function evaluations per tick",
               (min(float(r[4]) for r in rk), max(float(r[4]) for r in rk)), "",
               "explicit RK45 evaluations per 1 ms controller tick over the stiffness ratios it was run at"),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("servo", result, HERE / "results")
    text = result[0]
    print(text)
