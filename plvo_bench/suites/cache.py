"""A suite's sequences in the dataset cache: which folder holds each (drive, condition) of a
suite under the current code and variant (the content key), for the commands that read a
suite's data (``suite run``, ``leaderboard --suite``, ``export-sold2 --suite``). A stale
folder is refused, never read."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..dataset.cache import Entry, check_entry, entry_for, prepare_entry, sequence_key
from ..errors import PlvoError
from ..paths import project_root
from ..render.variant import VARIANT_ORDER, probe_variant, resolve_request
from ..suites.spec import Suite, SuiteSequence, load_suite, vocab_sequences

DEFAULT_CACHE = project_root() / "cache"  # the project's cache/, not the cwd's
SPLITS = ("eval", "train")

# ----------------------------------------------------------------------------- variant


def resolve_variant(requested: str = "auto") -> str:
    """The Mitsuba variant this machine renders ``requested`` with, found by the renderer's
    own probes (in child processes: the driver never imports Mitsuba)."""
    value, source = resolve_request(requested)
    if value != "auto":
        return value
    for name in VARIANT_ORDER[:-1]:
        if probe_variant(name)[0]:
            return name
    return "scalar_rgb"


@dataclass
class Planned:
    """One (drive, condition) of a suite and its cache entry."""

    seq: SuiteSequence
    condition: str
    entry: Entry
    variant: str

    @property
    def label(self) -> str:
        return f"{self.seq.name}/{self.condition}"

    @property
    def frames(self) -> int:
        return self.seq.scenario.drive.frames


def plan(suite: Suite, cache: str | Path, variant: str | None = None, *, create: bool = False) -> list[Planned]:
    """Every sequence's entry; ``create`` writes key.json + scenario.toml for missing ones.
    A stale folder (another key under the same name) raises :class:`CacheError`."""
    return _plan(suite, suite.sequences, cache, variant, create)


def vocab_plan(suite: Suite, cache: str | Path, variant: str | None = None, *, create: bool = False) -> list[Planned]:
    """The entries of the drives ORB-SLAM3's vocabulary is trained on (none unless the suite
    says ``[suite.orb_vocab] source = "training"``); ``suite render`` renders them too."""
    return _plan(suite, vocab_sequences(suite), cache, variant, create)


def with_vocab(planned: list[Planned], vocab: list[Planned]) -> list[Planned]:
    """``planned`` plus the vocabulary drives it does not hold already (a suite's own
    ``split = "train"`` drives are in both)."""
    keys = {p.entry.key for p in planned}
    return planned + [v for v in vocab if v.entry.key not in keys]


def _plan(suite: Suite, seqs: list[SuiteSequence], cache, variant: str | None, create: bool) -> list[Planned]:
    out, variants = [], {}
    for s in seqs:
        req = variant or s.scenario.render.variant
        v = variants.setdefault(req, resolve_variant(req))
        for c in s.conditions:
            label = f"suite {suite.name}: {s.name}/{c}"
            if create:
                entry = prepare_entry(cache, s.scenario, c, v, label)
            else:
                entry = entry_for(cache, sequence_key(s.scenario, c, v), c)
                check_entry(entry)
            out.append(Planned(s, c, entry, v))
    return out


def suite_sequences(
    suite_path: str | Path, cache: str | Path, split: str | None = None, variant: str | None = None
) -> list[Path]:
    """The sequence folders of a suite's (drive, condition)s in ``cache`` (``split``: only
    the ``eval`` or ``train`` drives); every one must be complete."""
    suite = load_suite(suite_path)
    planned = [p for p in plan(suite, cache, variant) if split is None or p.seq.split == split]
    if not planned:
        raise PlvoError(f"suite {suite.name}: no {split or ''} sequences".replace("  ", " "))
    missing = [p.label for p in planned if not p.entry.complete]
    if missing:
        raise PlvoError(
            f"suite {suite.name}: {len(missing)} of {len(planned)} sequences are not complete in the cache {cache} "
            f"(first: {missing[0]}); run 'plvo-bench suite render {suite_path} --cache {cache}' first"
        )
    return [Path(p.entry.sequence_dir) for p in planned]
