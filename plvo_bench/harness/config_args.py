"""``--config FILE`` / ``--set KEY=VALUE`` of the commands that run or list methods (run,
methods, all, leaderboard, suite run, nightly): layers over the shipped
``plvo_bench/methods/*.toml`` (schema: :mod:`plvo_bench.vo.methods`; the ``--set`` grammar:
:mod:`plvo_bench.settings`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..vo.methods import MethodsConfig, load_config


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="TOML file of [methods.NAME] / [suite.METHOD] / [leaderboard.points|lines] tables "
        "layered over the shipped ones (schema: plvo_bench/vo/methods.py)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        dest="sets",
        metavar="KEY=VALUE",
        help="override one key after --config: a TOML dotted key and a TOML value, e.g. "
        "'methods.\"orb+lsd-lbd\".conf.point_feature.max_keypoints=500', or the shorthand "
        "METHOD:KEY=VALUE, e.g. orb+lsd-lbd:point_feature.max_keypoints=500 (strings need quotes; "
        "checked before any work; repeatable)",
    )


def config_from_args(a: argparse.Namespace) -> MethodsConfig:
    return load_config(a.config, a.sets)
