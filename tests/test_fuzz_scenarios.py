"""Property: any scenario file either loads or raises a PlvoError (one line); an accepted
one builds its world and drive or raises a PlvoError, in bounded time. The generator is
the one tools/fuzz_cli.py uses at scale (see results/fuzz.json)."""

from __future__ import annotations

import atexit
import shutil
import tempfile
import time
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from fuzz_cli import random_scenario, structured_scenario, to_toml  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from plvo_bench.errors import PlvoError  # noqa: E402
from plvo_bench.scenario import load_scenario  # noqa: E402

FUZZ = settings(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
WORK = Path(tempfile.mkdtemp(prefix="plvo_fuzz_test_"))
atexit.register(shutil.rmtree, WORK, True)  # hypothesis bodies cannot take pytest's tmp_path


def _load(body: bytes):
    p = WORK / "s.toml"
    p.write_bytes(body)
    try:
        return load_scenario(p)
    except PlvoError as e:
        msg = str(e)
        assert "\n" not in msg and len(msg) < 1000, msg  # the CLI prints it as one line
        return None


@settings(FUZZ, max_examples=400)
@given(st.randoms(use_true_random=False))
def test_generated_scenarios_load_or_raise_plvo_error(rng):
    _load(random_scenario(rng, tiny=rng.random() < 0.5))


@settings(FUZZ, max_examples=150)
@given(st.binary(max_size=3000))
def test_arbitrary_bytes_load_or_raise_plvo_error(body):
    _load(body)


@settings(FUZZ, max_examples=150)
@given(
    st.dictionaries(
        st.sampled_from(["scenario", "world", "drive", "camera"]),
        st.dictionaries(
            st.sampled_from(
                [
                    "name",
                    "seed",
                    "blocks_x",
                    "block_size_m",
                    "floors_max",
                    "lamp_spacing_m",
                    "frames",
                    "fps",
                    "start_frame",
                    "mount_height_m",
                    "pitch_deg",
                    "width",
                ]
            ),
            st.one_of(st.integers(), st.floats(), st.text(max_size=20), st.booleans()),
            max_size=4,
        ),
        max_size=4,
    )
)
def test_typed_values_of_any_size_load_or_raise_plvo_error(data):
    _load(to_toml(data).encode("utf-8", "surrogatepass"))


@settings(FUZZ, max_examples=16)
@given(st.randoms(use_true_random=False))
def test_accepted_scenarios_build_world_and_drive(rng):
    from plvo_bench.jobs.render import prepare

    sc = _load(to_toml(structured_scenario(rng, tiny=True)).encode("utf-8", "surrogatepass"))
    if sc is None:
        return
    t0 = time.perf_counter()
    try:
        prep = prepare(sc)
    except PlvoError:
        return
    assert len(prep.drive) == sc.drive.frames
    assert time.perf_counter() - t0 < 60.0  # bounded: the size budget keeps small towns fast
