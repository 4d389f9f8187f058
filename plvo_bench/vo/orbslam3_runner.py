"""CLI + method glue for the ORB-SLAM3 peer: ``plvo-bench orb-vocab`` and the ``orbslam3`` method.

ORB-SLAM3 comes from the optional GPL-3.0 extra ``pyorbslam3``; nothing here imports it
(the run happens in a child process, see :mod:`plvo_bench.vo.orbslam3`).

Vocabulary choice for the method (first that applies), recorded in the result's config:
``vocab_path`` argument / config key, the ``PLVO_ORB_VOCAB`` environment variable, else a
vocabulary trained (and cached by content hash) from the sequence's own left frames.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from tqdm import tqdm

from ..dataset.reader import open_sequence
from ..errors import PlvoError
from ..registry import merge_config
from ..vo.methods import MethodError, MethodSpec, find_method
from ..vo.orb_vocab import train_vocabulary
from ..vo.orbslam3 import OrbSlamConfig, require_pyorbslam3, run_orbslam3
from ..vo.peers import EXTERNAL_RUNNERS, ExternalPeer, peer_of
from ..vo.types import VOResult

VOCAB_DEFAULTS = {
    "k": 10,
    "levels": 2,
    "seed": 0,
    "stride": 5,
    "max_images": 100,
    "max_features_per_image": 1000,
    "cache_dir": None,
}


def _open(sequence):
    if isinstance(sequence, (str, os.PathLike)):
        return open_sequence(sequence)
    return sequence


def training_images(sequences: Iterable, stride: int = 5, max_images: int = 100) -> Iterator:
    """Left frames 0, stride, 2*stride, ... of each sequence, at most ``max_images`` per sequence."""
    if stride < 1 or max_images < 1:
        raise PlvoError(f"orb-vocab: expected stride >= 1 and max_images >= 1, got {stride}, {max_images}")
    for s in sequences:
        seq = _open(s)
        for i in list(range(0, len(seq.timestamps), stride))[:max_images]:
            # the reader's image() skips loading the GT files that frame() also reads
            yield seq.image("left", i) if hasattr(seq, "image") else seq.frame(i).left


def train_from_sequences(
    sequences: list,
    *,
    out: str | Path | None = None,
    k: int = 10,
    levels: int = 2,
    seed: int = 0,
    stride: int = 5,
    max_images: int = 100,
    max_features_per_image: int = 1000,
    cache_dir=None,
    progress: bool = True,
) -> Path:
    """Train (or fetch from the cache) a vocabulary from rendered frames of ``sequences``."""
    sequences = [_open(s) for s in sequences]
    total = sum(min(len(range(0, len(s.timestamps), stride)), max_images) for s in sequences)
    bar = None
    if progress:
        bar = tqdm(total=total, desc="orb-vocab", unit="img")
    try:
        return train_vocabulary(
            training_images(sequences, stride, max_images),
            k=k,
            levels=levels,
            seed=seed,
            max_features_per_image=max_features_per_image,
            out_path=out,
            cache_dir=cache_dir,
            progress=bar.update if bar is not None else None,
        )
    finally:
        if bar is not None:
            bar.close()


RUNNER = "orbslam3"  # the name peers.toml's 'runner' gives, in vo.peers.EXTERNAL_RUNNERS
# the settings a method's conf (and a run's config) may hold, with their types: None = any
CONF_DEFAULTS: dict = {
    "vocab_path": None,
    "out": None,
    "vocab": VOCAB_DEFAULTS,
    **{f.name: f.default for f in dataclasses.fields(OrbSlamConfig)},
}


def check_conf(where: str, conf: dict) -> dict:
    """ORB-SLAM3's settings checked: the keys (``vocab_path``, ``vocab``, ``out`` and the
    :class:`OrbSlamConfig` fields), their types and finite numbers. The runner checks a
    run's settings with it, and ``--set`` / ``--config`` before any work."""
    fields = sorted(f.name for f in dataclasses.fields(OrbSlamConfig))
    unknown = sorted(map(str, set(conf) - set(CONF_DEFAULTS)))
    if unknown:
        raise MethodError(f"{where}: unknown keys {unknown}; expected vocab_path, vocab, out or one of {fields}")
    vocab = conf.get("vocab", {})
    bad = sorted(map(str, set(vocab) - set(VOCAB_DEFAULTS))) if isinstance(vocab, dict) else []
    if bad:
        raise MethodError(f"{where} 'vocab': unknown keys {bad}; expected {sorted(VOCAB_DEFAULTS)}")
    return merge_config(where, CONF_DEFAULTS, conf, MethodError)


def uses_orb_vocab(method: str | MethodSpec) -> bool:
    """Whether ``method`` runs ORB-SLAM3 through :func:`orbslam3_runner` (and so takes a
    ``vocab_path``); another method entry with this runner is another ORB-SLAM3 setting."""
    peer = peer_of(find_method(method))
    return peer is not None and peer.uses_orb_vocab


def suite_vocabulary(suite, vocab_planned: list, cache: str | Path, progress: bool = True) -> Path | None:
    """The vocabulary a suite's ORB-SLAM3 runs use: ``None`` for ``[suite.orb_vocab]
    source = "sequence"`` (each run trains its own), else one trained on the left frames of
    the suite's training worlds (``vocab_planned``: their cache entries, all complete),
    cached under ``<cache>/orbvocab`` by the hash of its images and settings."""
    spec = suite.meta.orb_vocab
    if spec.source != "training":
        return None
    missing = [p.label for p in vocab_planned if not p.entry.complete]
    if missing:
        raise PlvoError(
            f"suite {suite.name}: ORB-SLAM3's vocabulary is trained on the training worlds, but {len(missing)} "
            f"of them are not in the cache {cache} (first: {missing[0]}); run 'plvo-bench suite render' first"
        )
    path = train_from_sequences(
        [p.entry.sequence_dir for p in vocab_planned],
        k=spec.k,
        levels=spec.levels,
        seed=spec.seed,
        stride=spec.stride,
        max_images=spec.max_images,
        max_features_per_image=spec.max_features_per_image,
        cache_dir=Path(cache) / "orbvocab",
        progress=progress,
    )
    return path.resolve()  # workers may run elsewhere; the name holds the content hash


def with_vocab_config(method: str | MethodSpec, config: dict | None, vocab: Path | None) -> dict | None:
    """``config`` plus ``vocab_path`` when ``method`` is an ORB-SLAM3 run and the suite
    trained a vocabulary for it (an explicit ``vocab_path`` in ``config`` wins)."""
    if vocab is None or not uses_orb_vocab(method):
        return config
    return {"vocab_path": str(vocab), **(config or {})}


def run_orbslam3_method(
    sequence,
    out: str | Path | None = None,
    *,
    mode: str = "points",
    mask: str = "none",
    config: dict | None = None,
    progress: bool = True,
    timeout_s: float | None = None,
    **kw,
) -> VOResult:
    """The ``orbslam3`` method: find/train the vocabulary, run ORB-SLAM3 stereo on ``sequence``.

    ``sequence``: a sequence directory or an open sequence. ``out``: folder for ORB-SLAM3's
    settings, log and raw output (default: a fresh temporary folder). ``config``/``kw`` keys:
    ``vocab_path``, ``vocab`` (dict of :data:`VOCAB_DEFAULTS` overrides) and any
    :class:`~plvo_bench.vo.orbslam3.OrbSlamConfig` field.
    """
    require_pyorbslam3()
    if mode != "points" or mask != "none":
        raise PlvoError(
            f"orbslam3: only mode 'points' and mask 'none' exist (ORB-SLAM3 is a "
            f"point-feature system with its own front end), got mode {mode!r}, mask {mask!r}"
        )
    cfg = {**(config or {}), **kw}
    check_conf("orbslam3 config", cfg)
    cfg.pop("out", None)  # the raw output folder is the argument ``out``
    vocab_path = cfg.pop("vocab_path", None) or os.environ.get("PLVO_ORB_VOCAB")
    vocab_cfg = {**VOCAB_DEFAULTS, **cfg.pop("vocab", {})}
    seq = _open(sequence)
    source = "given"
    if vocab_path is None:
        vocab_path = train_from_sequences([seq], progress=progress, **vocab_cfg)
        source = "trained from this sequence's left frames"
    vocab_path = Path(vocab_path)
    if not vocab_path.is_file():
        raise PlvoError(f"{vocab_path}: vocabulary file not found")
    out_dir = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="plvo_orbslam3_"))
    # hand the child the directory when we have one, so it reads frames itself
    target = sequence if isinstance(sequence, (str, os.PathLike)) else seq
    result = run_orbslam3(
        target, vocab_path=vocab_path, out_dir=out_dir, timeout_s=timeout_s, config=OrbSlamConfig(**cfg)
    )
    result.config["vocab"]["source"] = source  # not out_dir: run.json records no machine's paths
    return result


def orbslam3_runner(
    seq,
    method: str | MethodSpec = "orbslam3",
    mode: str | None = None,
    mask: str = "none",
    config: dict | None = None,
    progress: bool = True,
) -> VOResult:
    """The ``runner`` of the ``orbslam3`` method (``plvo_bench/methods/peers.toml``), with
    ``plvo_bench.harness.run.run_method``'s runner signature.

    ORB-SLAM3 has a single (points) mode: ``None``, ``"points"`` and the CLI default
    ``"both"`` all run it; ``"lines"`` and mask ``"gt"`` are errors. Settings: the method's
    ``conf`` (methods data, ``--set methods.orbslam3.conf.n_features=2000``) under
    ``config``; both may carry ``out`` (raw output folder) besides the keys of
    :func:`run_orbslam3_method`. Another method entry with this runner is another setting.
    """
    if mode == "lines":
        raise PlvoError(f"{method}: mode 'lines' does not exist (ORB-SLAM3 tracks points only)")
    spec = find_method(method)  # a MethodSpec is itself; a name is the registered entry
    cfg = {**spec.conf, **(config or {})}
    out = cfg.pop("out", None)
    result = run_orbslam3_method(seq, out, mode="points", mask=mask, config=cfg, progress=progress)
    result.method = spec.name
    return result


def report_note(run: dict) -> str:
    """The note a report carries for an ORB-SLAM3 run (the peer's ``report_note``): its
    vocabulary is not the stock one, and what it is."""
    voc = (run["metrics"].get("config") or {}).get("vocab") or {}
    params = voc.get("params") or {}
    what = voc.get("vocabulary") or "vocabulary of unknown origin"
    return (
        f"ORB-SLAM3 ({run['condition']}): its bag-of-words vocabulary is NOT the stock ORBvoc.txt "
        f"({what}; {params.get('n_words', '?')} words, k={params.get('k', '?')}, "
        f"L={params.get('levels', '?')}, {params.get('n_images', '?')} training images; "
        f"{voc.get('source', 'source not recorded')}). ORB-SLAM3 is GPL-3.0 and ran in a subprocess."
    )


EXTERNAL_RUNNERS.register(RUNNER, "ORB-SLAM3 stereo in a subprocess (optional extra 'pyorbslam3')")(
    ExternalPeer(orbslam3_runner, check_conf, report_note, uses_orb_vocab=True)
)

# ----------------------------------------------------------------------------- CLI
