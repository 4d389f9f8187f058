"""``plvo-bench gate null|power``: argparse for :mod:`plvo_bench.suites.gate_analysis`."""

from __future__ import annotations

import argparse

from ..eval.power import DEFAULT_TRIALS
from ..paths import project_file
from ..suites.gate_analysis import gate_null, gate_power_analysis
from ..suites.nightly import DEFAULT_GATE


def _null(a: argparse.Namespace) -> int:
    r = gate_null(a.records, a.json, across_renders=a.across_renders)
    for row in r["spread"]:
        cv, move = row["drive_cv_median"], row["max_rel_move"]
        print(
            f"{row['method']:>24} {row['condition']:>8} {row['metric']:<30} "
            f"CV {'-' if cv is None else f'{100 * cv:.1f} %'}, largest move "
            f"{'-' if move is None else f'{100 * move:.1f} %'} ({row['n_drives']} drives x {row['n_reruns']} reruns)"
        )
    return 0


def _power(a: argparse.Namespace) -> int:
    r = gate_power_analysis(a.records, a.gate, a.json, trials=a.trials, seed=a.seed, across_renders=a.across_renders)
    for cond, h in r["headline"].items():
        mde = "-" if h["mde_simulated"] is None else f"{100 * h['mde_simulated']:.1f} %"
        need = ", ".join(f"{float(t):.0%}: {n if n else '-'}" for t, n in (h.get("drives_for_mde") or {}).items())
        print(f"{cond:>8}: best metric {h['method']} {h['metric']}, MDE {mde}; drives per cell for an MDE of {need}")
    return 0


ACROSS = (
    "render nulls: the records ran on the same drives rendered with other render.noise_seed values "
    "(other dataset keys); pair their drives by name"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gate", help="the gate's noise floor and power from null-rerun records")
    g = p.add_subparsers(dest="gate_command", metavar="ACTION", required=True)
    n = g.add_parser("null", help="how far null reruns move each metric (per method, condition, metric)")
    n.add_argument("records", nargs="+", metavar="RECORD", help="record.json files of null reruns of one suite")
    n.add_argument("--json", help="output JSON (default: results/gate_null.json)")
    n.add_argument("--across-renders", action="store_true", help=ACROSS)
    n.set_defaults(func=_null)
    w = g.add_parser("power", help="false-alarm rate, power curve and minimum detectable effect per metric")
    w.add_argument("records", nargs="+", metavar="RECORD", help="record.json files of null reruns of one suite")
    w.add_argument("--gate", type=project_file, default=str(DEFAULT_GATE), help="gate rules (default: %(default)s)")
    w.add_argument(
        "--trials", type=int, default=DEFAULT_TRIALS, help="simulated comparisons per effect (default: %(default)s)"
    )
    w.add_argument("--seed", type=int, default=0, help="seed of the simulated comparisons (default: %(default)s)")
    w.add_argument("--json", help="output JSON, PNG beside it (default: results/gate_power.json)")
    w.add_argument("--across-renders", action="store_true", help=ACROSS)
    w.set_defaults(func=_power)
