"""Does the exported noise-free IMU reproduce a drive's GT (issue 25's target)?

Not collected by pytest. Plans a scenario's drive exactly as ``plvo-bench render`` does (no
rendering), builds the IMU motion model through the frame poses (plvo_bench.world.imu),
samples the ideal readings at each rate, dead-reckons them with RK4 from the first GT state
(position, velocity, orientation) and records the worst position and orientation error at
the frames. Also records how far the model's speed at the frames is from the drive's own
speed profile, and the least forward speed (negative = rolling backwards at a stop). Usage::

    python tools/imu_check.py scenarios/default.toml --json results/imu_check.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from plvo_bench.jobs.render import prepare
from plvo_bench.provenance import write_result
from plvo_bench.scenario import load_scenario
from plvo_bench.world import imu

TARGET = {"max_position_error_m": 0.01, "max_rotation_error_deg": 0.01}


def check(scenario: Path, rates: list[float]) -> dict:
    d = prepare(load_scenario(scenario)).drive
    traj = imu.SmoothTrajectory(d.timestamps, d.T_world_left)
    speed = np.linalg.norm(traj.position(d.timestamps, 1), axis=1)
    by_rate = {}
    for r in rates:
        imu.check_rate(d.timestamps, r)
        by_rate[f"{r:g}"] = imu.consistency(traj, imu.ideal_imu(traj, r))
    path = float(np.linalg.norm(np.diff(d.T_world_left[:, :3, 3], axis=0), axis=1).sum())
    return {
        "scenario": str(scenario),
        "frames": len(d),
        "duration_s": float(d.timestamps[-1] - d.timestamps[0]),
        "path_length_m": path,
        "stopped_intervals": int(traj.still.sum()),
        "integrator": "RK4 on (p, v, q), step = 2 samples (the middle sample is the midpoint)",
        "target": TARGET,
        "by_rate_hz": by_rate,
        "model_speed_vs_drive_speed_max_mps": float(np.abs(speed - d.speed_mps).max()),
        "min_forward_speed_mps": imu.min_forward_speed(traj),
        "meets_target": all(
            v["max_position_error_m"] < TARGET["max_position_error_m"]
            and v["max_rotation_error_deg"] < TARGET["max_rotation_error_deg"]
            for v in by_rate.values()
        ),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path, help="scenario TOML whose drive is checked")
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 200.0, 400.0], help="IMU rates (Hz)")
    ap.add_argument("--json", type=Path, default=None, help="write the result here (with provenance)")
    a = ap.parse_args(argv)
    res = check(a.scenario, a.rates)
    for r, v in res["by_rate_hz"].items():
        print(
            f"{r:>6} Hz: max position error {v['max_position_error_m']:.3e} m, "
            f"max rotation error {v['max_rotation_error_deg']:.3e} deg"
        )
    print(f"meets target: {res['meets_target']}")
    if a.json:
        write_result(a.json, res, sys.argv)
    return 0 if res["meets_target"] else 1


if __name__ == "__main__":
    sys.exit(main())
