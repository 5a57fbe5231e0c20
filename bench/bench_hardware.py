"""The paper's bar on the robot as hardware (docs/plant.md, "Findings on hardware.yaml").

    ./run python bench/bench_hardware.py [--designs robust,mo,ga] [--seed 0] [--quick]

Runs the 1 m move (ROS-free, twipr_bringup.offline.runner.ClosedLoop, 5 s) on
twipr.yaml (the ideal robot), on twipr_bringup/config/hardware.yaml, and on hardware.yaml
with each effect switched off alone, with each current-PI design, and prints one
markdown table: time into the 2 cm band, final error, pitch and yaw range, RMS pitch
rate, the pitch's oscillation (RMS of the pitch minus its 0.2 s moving average) and the
current tracking error (RMS of the true current minus the setpoint the PI used).
Designs: robust (the project's, designed for the current loop's delay), mo, ga, and
robust-published (the paper's printed robust gains, robust_method backward_euler). The paper's
bar: within 2 cm by 3.6 s, |pitch| <= 3 deg, |yaw| <= 0.3 deg.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.offline.runner import ClosedLoop
from twipr_msgs_py.params.file import read_params_file
from twipr_msgs_py.params.overrides import apply_sets
from twipr_sim.params import params_from_mapping

HARDWARE = Path(DEFAULT_PARAMS_FILE).parent / "hardware.yaml"

EFFECTS: dict[str, tuple[str, ...]] = {
    # the backlash needs the motor side's inertia: off with it
    "rotor inertia (and so backlash)": ("robot.rotor_inertia=0", "robot.gear_backlash=0"),
    "backlash": ("robot.gear_backlash=0",),
    "slip": ("robot.floor_friction=0",),
    "gear efficiency": ("robot.gear_efficiency=1",),
    "Coulomb friction": ("robot.coulomb_friction=0",),
    "battery": ("robot.battery_cells=0",),
    "PWM resolution": ("robot.pwm_levels=0",),
    "dead time": ("robot.driver_dead_time=0",),
    "on-resistance": ("robot.driver_on_resistance=0",),
    "IMU filter delay": ("sensors.gyro_filter_delay=0", "sensors.accel_filter_delay=0"),
    "accel offset": ("sensors.accel_bias_std=0.02",),
    # the current loop's delay derived per wheel from the driver's timing, or instead the
    # fitted 0.5 sample of both wheels (twipr.yaml's)
    "derived delay": ("robot.current_loop_delay_derived=false",),
    # not in hardware.yaml (no source): what a breakaway torque twice τ_c would add
    "stiction 0.02 N m (on)": ("robot.stiction_torque=0.02",),
    # two at once: what it takes to meet the bar again
    "gear losses (efficiency and Coulomb)": ("robot.gear_efficiency=1",
                                             "robot.coulomb_friction=0"),
    "gear losses and rotor inertia (and so backlash)": (
        "robot.gear_efficiency=1", "robot.coulomb_friction=0", "robot.rotor_inertia=0",
        "robot.gear_backlash=0"),
}


PUBLISHED = "robust-published"  # the paper's printed robust gains (backward Euler)


def run(path: Path, sets: tuple[str, ...], pi: str, seed: int) -> dict[str, float]:
    if pi == PUBLISHED:  # the paper's design as printed, not redesigned for the delay
        sets, pi = (*sets, "current_pi.robust_method=backward_euler"), "robust"
    cfg = apply_sets(read_params_file(path), list(sets))
    log = ClosedLoop(params_from_mapping(cfg), pi=pi, seed=seed, config=cfg).run(
        goal=(1.0, 0.0, 0.0), duration=5.0)
    m = log.metrics()
    th = np.degrees(log.state[:, 1])
    k = 80  # 0.2 s at the 2.5 ms LQR rate
    smooth = np.convolve(th, np.ones(k) / k, mode="same")
    osc = float(np.sqrt(np.mean((th - smooth)[k:-k] ** 2)))
    ripple = float(np.sqrt(np.mean((log.current_true - log.current_ref) ** 2)))
    return {
        "reach": m["reach_time_s"], "err_cm": m["final_position_error_m"] * 100.0,
        "pitch": max(abs(m["pitch_gravity_min_deg"]), abs(m["pitch_gravity_max_deg"])),
        "yaw": max(abs(m["yaw_min_deg"]), abs(m["yaw_max_deg"])),
        "thd_rms": float(np.degrees(np.sqrt(np.mean(log.state[:, 4] ** 2)))),
        "osc": osc, "ripple_ma": ripple * 1e3, "fallen": m["fallen"]}


def meets(r: dict[str, float]) -> bool:
    return (r["reach"] is not None and r["reach"] <= 3.6 and r["pitch"] <= 3.0
            and r["yaw"] <= 0.3 and not r["fallen"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--designs", default=f"robust,mo,ga,{PUBLISHED}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="ideal and hardware.yaml only")
    args = ap.parse_args()
    rows = [("ideal (twipr.yaml)", Path(DEFAULT_PARAMS_FILE), ()),
            ("hardware.yaml", HARDWARE, ())]
    if not args.quick:
        rows += [(f"hardware, {name}" + ("" if name.endswith("(on)") else " off"), HARDWARE,
                  sets) for name, sets in EFFECTS.items()]
    print("| configuration | PI | 2 cm band [s] | final err [cm] | max pitch [deg] | "
          "max yaw [deg] | RMS pitch rate [deg/s] | pitch oscillation [deg] | "
          "current tracking RMS [mA] | bar |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, path, sets in rows:
        for pi in args.designs.split(","):
            r = run(path, sets, pi, args.seed)
            reach = "–" if r["reach"] is None else f"{r['reach']:.3f}"
            print(f"| {label} | {pi} | {reach} | {r['err_cm']:.2f} | {r['pitch']:.2f} | "
                  f"{r['yaw']:.3f} | {r['thd_rms']:.2f} | {r['osc']:.3f} | "
                  f"{r['ripple_ma']:.1f} | {'meets' if meets(r) else 'misses'}"
                  f"{' (fell)' if r['fallen'] else ''} |", flush=True)


if __name__ == "__main__":
    main()
