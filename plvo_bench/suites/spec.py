"""Benchmark suites (``suites/*.toml``): which drives to render and run, as data.

A suite names scenario files plus per-entry overrides; loading it yields concrete
:class:`~plvo_bench.scenario.Scenario` objects, one per drive. Layout::

    [suite]
    name = "nightly"
    conditions = ["clear", "fog"]      # default condition subset of every entry (empty: all)
    methods = ["orb+lsd-lbd"]          # what `suite run` runs (main job's method suite entries)
    chunk_frames = 25                  # frames per render work unit
    min_drive_m = 100.0                # `suite render` refuses shorter planned drives
    training = ["../scenarios/train_a.toml"]  # worlds the learned matchers were trained on

    [suite.orb_vocab]                  # ORB-SLAM3's bag-of-words vocabulary (default: source = "sequence")
    source = "training"                # train it on the training worlds' frames, rendered into the cache
    stride = 1                         # every stride-th left frame of each training drive and condition

    [defaults.drive]                   # layered under every entry's own overrides
    fps = 10.0

    [[sequences]]
    scenario = "../scenarios/default.toml"  # relative to the suite file
    name = "town"                      # default: the scenario's name
    seeds = [101, 102]                 # or seed = 101; several seeds -> town_s101, town_s102
    split = "eval"                     # eval | train (train worlds must not be eval worlds)
    conditions = ["clear", "fog", "night", "glare"]
    [sequences.drive]                  # overrides: world | drive | camera | render tables
    frames = 100

Validation reuses the scenario loader's pieces (``read_toml``, ``from_table``,
``ScenarioError``): an unknown key or a bad value is one line naming the suite file, the
key and what was expected.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ScenarioError
from ..paths import NAME_RULE, is_safe_name

# The scenario loader's range checks: private there, reused so a suite override obeys exactly
# the rules a scenario file does (one validator, not two).
from ..scenario import (  # noqa: PLC2701
    CameraSpec,
    DriveSpec,
    RenderSpec,
    Scenario,
    WorldSpec,
    _check_names,
    _check_ranges,
    _check_spec_ranges,
    from_table,
    load_scenario,
    read_toml,
)

SPLITS = ("eval", "train")
OVERRIDE_SECTIONS: dict[str, type] = {
    "world": WorldSpec,
    "drive": DriveSpec,
    "camera": CameraSpec,
    "render": RenderSpec,
}


@dataclass
class OrbVocabSpec:
    """``[suite.orb_vocab]``: the frames ORB-SLAM3's vocabulary is trained on, and its size.

    ``source = "sequence"`` (the default) trains one from each run's own left frames, which
    gives the peer a vocabulary of the very drive it is scored on. ``"training"`` trains one
    vocabulary from the suite's training worlds (``training`` files and ``split = "train"``
    entries, all their conditions): closer to ORB-SLAM3's stock vocabulary, which is trained
    on images it never tracks. ``suite render`` renders those worlds into the cache as well.
    """

    source: str = "sequence"
    k: int = 10  # branching factor
    levels: int = 2  # tree depth: up to k**levels words
    seed: int = 0
    stride: int = 5
    max_images: int = 100  # per training sequence
    max_features_per_image: int = 1000


VOCAB_SOURCES = ("sequence", "training")
# Both ends of every number (k and levels: ORB-SLAM's loader limits; 20**6 words is already
# more than the stock vocabulary's 10**6).
VOCAB_RANGES: dict[str, tuple[int, int]] = {
    "k": (2, 20),
    "levels": (1, 6),
    "seed": (0, 2**32 - 1),
    "stride": (1, 10000),
    "max_images": (1, 100000),
    "max_features_per_image": (1, 100000),
}


@dataclass
class SuiteMeta:
    name: str = "unnamed"
    description: str = ""
    conditions: list[str] = field(default_factory=list)
    methods: list[str] = field(default_factory=lambda: ["orb+lsd-lbd"])
    chunk_frames: int = 25
    min_drive_m: float = 0.0
    training: list[str] = field(default_factory=list)
    # runs per sequence of a method marked stochastic (ORB-SLAM3): its row is the median,
    # with the spread beside it (one run of a stochastic peer says little)
    repeats: int = 3
    orb_vocab: OrbVocabSpec = field(default_factory=OrbVocabSpec)
    # the gate rules this suite is judged by, relative to the suite file ("": suites/gate.toml):
    # a suite of few short drives can afford only a few marks under the record-level control
    gate: str = ""


@dataclass
class EntrySpec:
    """One ``[[sequences]]`` table before expansion (override tables kept raw)."""

    scenario: str = ""
    name: str = ""
    seed: int | None = None
    seeds: list[int] = field(default_factory=list)
    split: str = "eval"
    conditions: list[str] = field(default_factory=list)
    world: dict = field(default_factory=dict)
    drive: dict = field(default_factory=dict)
    camera: dict = field(default_factory=dict)
    render: dict = field(default_factory=dict)


@dataclass
class SuiteSequence:
    """One concrete drive of a suite: a validated scenario and the conditions to render."""

    name: str
    scenario: Scenario
    conditions: list[str]
    split: str
    source: Path  # the scenario file it came from


@dataclass
class Suite:
    path: Path
    meta: SuiteMeta
    sequences: list[SuiteSequence]

    @property
    def name(self) -> str:
        return self.meta.name

    def split(self, split: str) -> list[SuiteSequence]:
        return [s for s in self.sequences if s.split == split]

    @property
    def gate_path(self) -> Path | None:
        """The suite's own gate rules (``[suite] gate``), None for the shipped default."""
        return _resolve(self.path, self.meta.gate) if self.meta.gate else None


def _resolve(base: Path, rel: str) -> Path:
    p = Path(rel)
    return p if p.is_absolute() else (base.parent / p)


def _merge(defaults: dict, own: dict) -> dict:
    """``own`` over ``defaults``, one table level deep (override sections are flat)."""
    return {**defaults, **own}


def _override(sc: Scenario, entry: EntrySpec, defaults: dict[str, dict], file: str, where: str) -> Scenario:
    """The scenario with this entry's (and the suite defaults') tables layered over it."""
    sc = copy.deepcopy(sc)
    for section, cls in OVERRIDE_SECTIONS.items():
        table = _merge(defaults.get(section, {}), getattr(entry, section))
        if table:
            base = dataclasses.asdict(getattr(sc, section))
            setattr(sc, section, from_table(cls, table, file, f"{where}.{section}", base=base))
    return sc


def _check_scenario(sc: Scenario, file: str, where: str) -> None:
    """The scenario loader's checks on the overridden scenario; keys gain the entry's prefix."""
    try:
        _check_names(sc, file)
        _check_ranges(sc, file)
        _check_spec_ranges(sc, file)
    except ScenarioError as e:
        raise ScenarioError(
            file, f"{where}.{e.key}", f"{e.expected} (in {sc.path} with this entry's overrides)", e.got
        ) from None


def _seeds(entry: EntrySpec, sc: Scenario, file: str, where: str) -> list[int]:
    if entry.seed is not None and entry.seeds:
        raise ScenarioError(file, f"{where}.seeds", "either seed or seeds, not both", entry.seeds)
    if entry.seeds:
        if len(set(entry.seeds)) != len(entry.seeds):
            raise ScenarioError(file, f"{where}.seeds", "distinct seeds", entry.seeds)
        return list(entry.seeds)
    return [entry.seed if entry.seed is not None else sc.meta.seed]


def _conditions(entry: EntrySpec, meta: SuiteMeta, sc: Scenario, file: str, where: str) -> list[str]:
    names = entry.conditions or meta.conditions or list(sc.conditions)
    key = f"{where}.conditions" if entry.conditions else "suite.conditions"
    for n in names:
        if n not in sc.conditions:
            raise ScenarioError(file, key, f"conditions defined in {sc.path} ({', '.join(sc.conditions)})", n)
    if len(set(names)) != len(names):
        raise ScenarioError(file, key, "distinct condition names", names)
    return list(names)


def _expand(entry: EntrySpec, meta: SuiteMeta, defaults: dict[str, dict], path: Path, i: int) -> list[SuiteSequence]:
    file, where = str(path), f"sequences[{i}]"
    if not entry.scenario:
        raise ScenarioError(file, f"{where}.scenario", "a scenario file path (relative to the suite file)")
    if entry.split not in SPLITS:
        raise ScenarioError(file, f"{where}.split", " | ".join(SPLITS), entry.split)
    src = _resolve(path, entry.scenario)
    base = load_scenario(src)  # its own errors name the scenario file
    base = _override(base, entry, defaults, file, where)
    conditions = _conditions(entry, meta, base, file, where)
    seeds = _seeds(entry, base, file, where)
    stem = entry.name or base.meta.name
    out = []
    for seed in seeds:
        sc = copy.deepcopy(base)
        sc.meta.seed = seed
        sc.meta.name = f"{stem}_s{seed}" if len(seeds) > 1 else stem
        _check_scenario(sc, file, where)
        out.append(SuiteSequence(sc.meta.name, sc, conditions, entry.split, src))
    return out


def _check_meta(meta: SuiteMeta, file: str) -> None:
    if not is_safe_name(meta.name):
        raise ScenarioError(file, "suite.name", NAME_RULE, meta.name)
    if not 1 <= meta.chunk_frames <= 10000:
        raise ScenarioError(file, "suite.chunk_frames", "an integer in [1, 10000] frames", meta.chunk_frames)
    if not 1 <= meta.repeats <= 100:
        raise ScenarioError(file, "suite.repeats", "an integer in [1, 100] runs of a stochastic method", meta.repeats)
    if not 0.0 <= meta.min_drive_m <= 1e6:
        raise ScenarioError(file, "suite.min_drive_m", "a length in [0, 1e6] metres", meta.min_drive_m)
    v = meta.orb_vocab
    if v.source not in VOCAB_SOURCES:
        raise ScenarioError(file, "suite.orb_vocab.source", " or ".join(VOCAB_SOURCES), v.source)
    for key, (lo, hi) in VOCAB_RANGES.items():
        if not lo <= getattr(v, key) <= hi:
            raise ScenarioError(file, f"suite.orb_vocab.{key}", f"an integer in [{lo}, {hi}]", getattr(v, key))


def _defaults(data: dict, file: str) -> dict[str, dict]:
    table = data.get("defaults", {})
    if not isinstance(table, dict):
        raise ScenarioError(file, "defaults", "a table of override tables ([defaults.drive], ...)", table)
    for key, value in table.items():
        if key not in OVERRIDE_SECTIONS:
            raise ScenarioError(file, f"defaults.{key}", f"one of {', '.join(OVERRIDE_SECTIONS)}", key)
        if not isinstance(value, dict):
            raise ScenarioError(file, f"defaults.{key}", "a table", value)
    return table


# A suite is a plan of renders: 1,000 drives is days of rendering on one machine. The cap is
# checked from the seed counts before any scenario is loaded or expanded, so a suite file
# with 100k seeds is refused at once instead of running for minutes with no output.
MAX_SUITE_DRIVES = 1000


def _check_drive_count(entries: list, file: str) -> None:
    total = 0
    for i, t in enumerate(entries):
        seeds = t.get("seeds") if isinstance(t, dict) else None
        total += len(seeds) if isinstance(seeds, list) and seeds else 1
        if total > MAX_SUITE_DRIVES:
            raise ScenarioError(
                file, f"sequences[{i}].seeds", f"at most {MAX_SUITE_DRIVES} drives in a suite", f"{total} or more"
            )


def load_suite(path: str | Path) -> Suite:
    """Read and validate a suite file; every error names the file, the key and what was expected."""
    path = Path(path)
    file = str(path)
    data = read_toml(path, "suite", {"suite", "defaults", "sequences"})
    table = data.get("suite", {})
    if not isinstance(table, dict):
        raise ScenarioError(file, "suite", "a table", table)
    table = dict(table)
    vocab = from_table(OrbVocabSpec, table.pop("orb_vocab", {}), file, "suite.orb_vocab")
    meta = from_table(SuiteMeta, table, file, "suite")
    meta.orb_vocab = vocab
    _check_meta(meta, file)
    if meta.gate and not _resolve(path, meta.gate).is_file():
        raise ScenarioError(file, "suite.gate", "a gate rules file (relative to the suite file)", meta.gate)
    defaults = _defaults(data, file)
    entries = data.get("sequences", [])
    if not isinstance(entries, list) or not entries:
        raise ScenarioError(file, "sequences", "at least one [[sequences]] table", entries)
    _check_drive_count(entries, file)
    seqs: list[SuiteSequence] = []
    for i, table in enumerate(entries):
        entry = from_table(EntrySpec, table, file, f"sequences[{i}]")
        for sec in OVERRIDE_SECTIONS:
            if not isinstance(getattr(entry, sec), dict):
                raise ScenarioError(file, f"sequences[{i}].{sec}", "a table", getattr(entry, sec))
        seqs.extend(_expand(entry, meta, defaults, path, i))
    _check_unique_names(seqs, file)
    suite = Suite(path, meta, seqs)
    check_heldout(suite.split("train") + training_sequences(suite), suite.split("eval"), file)
    return suite


def _check_unique_names(seqs: list[SuiteSequence], file: str) -> None:
    seen: set[str] = set()
    for s in seqs:
        if s.name in seen:
            raise ScenarioError(file, "sequences", "distinct sequence names (set name = ... per entry)", s.name)
        seen.add(s.name)


def training_sequences(suite: Suite) -> list[SuiteSequence]:
    """The scenario files named in ``suite.training`` (the learned matchers' training worlds)."""
    out = []
    for i, rel in enumerate(suite.meta.training):
        src = _resolve(suite.path, rel)
        if not src.is_file():
            raise ScenarioError(suite.path, f"suite.training[{i}]", "an existing scenario file", str(src))
        sc = load_scenario(src)
        out.append(SuiteSequence(sc.name, sc, list(sc.conditions), "train", src))
    return out


def vocab_sequences(suite: Suite) -> list[SuiteSequence]:
    """The drives ORB-SLAM3's vocabulary is trained on (``[suite.orb_vocab] source``):
    none for ``"sequence"``, the training worlds for ``"training"``."""
    if suite.meta.orb_vocab.source != "training":
        return []
    seqs = training_sequences(suite) + suite.split("train")
    if not seqs:
        raise ScenarioError(
            suite.path,
            "suite.orb_vocab.source",
            'training worlds to train on (suite.training or split = "train")',
            "training",
        )
    return seqs


def check_heldout(train: list[SuiteSequence], heldout: list[SuiteSequence], file: str | Path) -> None:
    """Held-out worlds share no world seed with training worlds (the rule train-matcher
    applies to its --data / --val folders, applied to suites): a world is its seed."""
    seeds = {s.scenario.meta.seed: s for s in train}
    for s in heldout:
        if s.scenario.meta.seed in seeds:
            t = seeds[s.scenario.meta.seed]
            raise ScenarioError(
                file,
                f"sequences ({s.name})",
                f"a held-out world whose seed is not a training "
                f"world's (seed {s.scenario.meta.seed} is also {t.name}, from {t.source})",
                s.scenario.meta.seed,
            )


def check_suites_disjoint(train_suite: Suite, heldout_suite: Suite) -> None:
    """Every world of ``train_suite`` (all its sequences and its training files) is absent
    from ``heldout_suite``'s evaluation sequences."""
    check_heldout(
        train_suite.sequences + training_sequences(train_suite), heldout_suite.split("eval"), heldout_suite.path
    )


def as_suite(suite: Suite | str | Path) -> Suite:
    """A parsed suite as it is, a path loaded: commands parse the suite file once and hand
    the :class:`Suite` down instead of each layer reading the file again."""
    return suite if isinstance(suite, Suite) else load_suite(suite)
