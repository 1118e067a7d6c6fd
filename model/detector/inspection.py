"""Running the decoder for inspection: one frame at a time, with what-ifs on its priors.

The inspector and the exporters ask for a frame under a variant and a set of what-ifs; this module
does the work and remembers it. The backbone runs once per frame (its priors are kept in a bounded
LRU, :mod:`model.detector.lru`), the what-ifs (:mod:`model.detector.what_ifs`) are applied to a
copy, the decoder runs with a full :class:`DecoderTrace` (kept in a second bounded LRU, so flipping
a toggle back costs nothing), and the last block's output is post-processed, matched to the ground
truth and scored for the frame. Runs over many frames go side by side on threads or forked
processes (:mod:`model.detector.workers`).
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from model.checkpoint import CheckpointError
from model.data.domain import out_of_domain
from model.data.log import Frame, Log
from model.detector.evaluation import FramePredictions, evaluate_frames
from model.detector.interface import Detector, run_on_frame
from model.detector.loading import load_detector
from model.detector.lru import BoundedLRU
from model.detector.matcher import HungarianMatcher, assign
from model.detector.metrics3d import frame_outcomes
from model.detector.postprocess import postprocess, top_predictions
from model.detector.targets import frame_targets, target_rows
from model.detector.trace import DecoderTrace
from model.detector.variants import SHOWN_VARIANTS
from model.detector.variants import label as variant_label
from model.detector.what_ifs import WhatIf, apply_what_ifs
from model.detector.workers import can_fork, forked_frames, threaded_frames
from model.detector.zoo import available
from model.errors import UserError
from model.priors.interface import PriorOutputs
from model.priors.oracle import OracleSource
from model.priors.sources import BackboneSource

#: Frames whose backbone priors stay in memory (about 3 MB each at 6 x 384 x 224).
PRIOR_FRAMES = 24
#: Decoder results that stay in memory (frame x variant x what-ifs).
TRACES = 96
#: Bytes of tensors and arrays the two caches may hold together, by default (``--cache-mb``):
#: a third for the backbone's priors, the rest for decoder results.
CACHE_BYTES = 1024 * 2**20
#: Ground truth within this range (metres) is what the matcher pairs queries with, as in training.
TARGET_RANGE = 60.0


@dataclass
class FrameResult:
    """One decoder run on one frame.

    ``priors``: what the decoder saw (after the what-ifs); ``trace``: its trace (full on request,
    :meth:`Inspection.run`); ``predictions``:
    the best (query, class) pairs of the last block (:func:`postprocess`: ``boxes`` [K, 7],
    ``scores`` [K], ``classes`` [K], ``queries`` [K]); ``match_gt`` [Q]: per query the index into
    the frame's boxes that the Hungarian matcher gives it (-1: none) and ``match_cost`` [Q] its cost
    (NaN: none); ``decoder_ms``: wall time of the decoder forward pass.
    """

    variant: str
    priors: PriorOutputs
    trace: DecoderTrace
    predictions: dict[str, np.ndarray]
    match_gt: np.ndarray
    match_cost: np.ndarray
    decoder_ms: float
    cached: bool = field(default=False)
    #: What is derived from this trace, computed once: (block, nms) -> :meth:`layer_predictions`,
    #: and :meth:`outcomes` per frame and threshold (a copy made with another trace starts empty;
    #: the copies a cache hit hands out share it).
    layer_memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def layer_predictions(self, layer: int, nms: bool = True) -> dict[str, np.ndarray]:
        """The best (query, class) pairs of block ``layer`` (-1: the last), chosen as the last
        block's are (:func:`top_predictions`; with ``nms``, rescored along the rays and
        suppressed), computed once per result."""
        layer = range(len(self.trace.layers))[layer]
        key = (layer, nms)
        if key not in self.layer_memo:
            block = self.trace.layers[layer]
            self.layer_memo[key] = top_predictions(block.scores, block.boxes, self.trace.origins, nms=nms)
        return self.layer_memo[key]

    @property
    def full(self) -> bool:
        """Whether the trace has the sampling locations and attention weights."""
        return bool(self.trace.layers) and self.trace.layers[0].uv is not None

    def outcomes(self, frame: Frame, min_score: float, nms: bool = True) -> dict[str, np.ndarray]:
        """True and false positives and misses at BEV IoU 0.1 (:func:`frame_outcomes`) of the
        predictions, or without ``nms`` of the last block's raw best pairs; computed once per
        result, frame and threshold (a tab asks again at every redraw), as read-only arrays."""
        key = ("outcomes", str(frame.log_dir), frame.index, float(min_score), nms)
        if key not in self.layer_memo:
            p = self.predictions if nms else self.layer_predictions(-1, nms=False)
            found = frame_outcomes(p["boxes"], p["scores"], p["classes"], frame.boxes, frame.classes, min_score)
            for array in found.values():
                array.flags.writeable = False  # shared by every later call
            self.layer_memo[key] = found
        return self.layer_memo[key]


@dataclass
class _Found:
    value: object = None
    owner: threading.Event | None = None  # set when this thread computes the value


def _result_key(frame: Frame, variant: str, what: WhatIf) -> tuple:
    """The key of a decoder result in :class:`Inspection`'s cache."""
    return (str(frame.log_dir), frame.index, variant, what)


def _cache_hit(found: FrameResult) -> FrameResult:
    """What a cache hit hands out: a copy marked cached, sharing the trace and its memo."""
    hit = dataclasses.replace(found, cached=True)
    hit.layer_memo = found.layer_memo  # the same trace
    return hit


class Inspection:
    """The decoders of every available variant over one backbone, with bounded caches of recent
    frames' priors (:data:`PRIOR_FRAMES`) and decoder results (:data:`TRACES`), both within one
    budget of bytes.

    Thread-safe, and computed once: a thread that asks for what another is computing waits for
    it, and different frames or variants compute side by side (a tab's click need not wait for
    the background worker preparing another frame)."""

    @property
    def cached_bytes(self) -> int:
        """Bytes the two caches hold now (a result's priors may share tensors with the priors
        cache and are then counted twice: the budget errs on the safe side)."""
        return self._priors.bytes + self._results.bytes

    @property
    def evicted_bytes(self) -> int:
        """Bytes the two caches have dropped so far (freed, though not always given back to the
        system: ``inspector.memory``)."""
        return self._priors.evicted + self._results.evicted

    def __init__(
        self,
        backbone: str | Path,
        checkpoints: str | Path | dict[str, Path],
        detectors: dict[str, Detector] | None = None,
        cache_bytes: int = CACHE_BYTES,
        precision: str = "float32",
        frame_processes: bool = False,
    ):
        """``checkpoints``: a folder of shipped decoders or variant -> checkpoint; ``detectors``:
        further detectors by name (any :class:`Detector`), shown after the decoder variants;
        ``cache_bytes``: the memory budget of the two caches together (:data:`CACHE_BYTES`);
        ``precision``: the backbone's arithmetic (``model.priors.sources.PRECISIONS``);
        ``frame_processes``: :meth:`ahead` computes its frames in forked worker processes instead
        of threads, where the system forks (:data:`model.detector.workers.FORKS`) and this process runs no other thread
        then (as ``priorlens export``): a child inherits every lock another thread holds at the
        fork, and a server's threads (the inspector's) may hold torch's. Elsewhere, threads."""
        if cache_bytes < 1:
            raise ValueError(f"cache_bytes: expected a positive number of bytes, got {cache_bytes}")
        self.source = BackboneSource(backbone, precision=precision)
        self.oracle = OracleSource(self.source.features)
        self.checkpoints = available(checkpoints) if isinstance(checkpoints, (str, Path)) else dict(checkpoints)
        self._models: dict[str, Detector] = dict(detectors or {})
        self._plugged = list(detectors or {})
        self._histories: dict[str, dict] = {}
        self._priors = BoundedLRU(PRIOR_FRAMES, cache_bytes // 3)
        self._results = BoundedLRU(TRACES, cache_bytes - cache_bytes // 3)
        self._matcher = HungarianMatcher()
        self._lock = threading.RLock()  # the caches, the models and the oracle's knobs
        self._computing: dict = {}  # key -> threading.Event, set when that computation ends
        self._computers: dict = {}  # key -> the ident of the thread computing it
        self._waiting: dict = {}  # key -> how many threads wait for it
        #: Called (no lock held) each time a thread starts to wait for another's computation: the
        #: background worker's cue to go on with what it paused (:meth:`awaited`).
        self.on_wait = None
        self.frame_processes = frame_processes

    @property
    def variants(self) -> list[str]:
        """The variants with a checkpoint, in the paper's order, then the plugged-in detectors."""
        return [v for v in SHOWN_VARIANTS if v in self.checkpoints] + self._plugged

    def model(self, variant: str) -> Detector:
        if variant not in self.checkpoints and variant not in self._models:
            have = ", ".join(self.variants) or "none"
            raise UserError(f"no checkpoint for the variant {variant!r} (available: {have})")
        with self._lock:
            if variant not in self._models:
                path = self.checkpoints[variant]
                detector, doc = load_detector(path)
                if detector.variant != variant:  # the config decides, not the file name
                    raise CheckpointError(
                        f"{path}.json: config: this is a checkpoint of {detector.variant}, not of {variant}"
                    )
                self._models[variant] = detector
                self._histories[variant] = doc.get("history", {})
            return self._models[variant]

    def history(self, variant: str) -> dict:
        """The training history a variant's checkpoint holds (``loss``: ``step``, ``epoch``,
        ``total`` per record); empty for a plugged-in detector or a checkpoint without one."""
        self.model(variant)
        return self._histories.get(variant, {})

    def out_of_domain(self, log: Log, variant: str | None) -> str | None:
        """One line on how ``log``'s cameras and data differ from those the backbone, else the
        ``variant``'s decoder, was trained on (:func:`model.data.domain.out_of_domain`); None
        where they do not, or the checkpoints do not say."""
        line = out_of_domain(self.source.trained_on, "backbone", log)
        if line is None and variant in self.checkpoints:
            line = out_of_domain(self.history(variant).get("trained_on"), f"{variant_label(variant)} decoder", log)
        return line

    def validate(self) -> list[str]:
        """Load every checkpoint now; drop the ones that cannot serve and return one line each."""
        errors = []
        for variant in list(self.checkpoints):
            try:
                self.model(variant)
            except UserError as e:
                errors.append(str(e))
                del self.checkpoints[variant]
        return errors

    def backbone_priors(self, frame: Frame) -> PriorOutputs:
        """The backbone's priors of ``frame``, computed once while it stays in the LRU."""
        key = ("priors", str(frame.log_dir), frame.index)
        with self._claim(key, lambda: self._priors.get(key[1:])) as found:
            if found.value is None:
                found.value = self.source(frame)
                with self._lock:
                    self._priors.put(key[1:], found.value)
            return found.value

    @contextmanager
    def _claim(self, key, cached):
        """``found.value`` is ``cached()`` (under the lock) when that is not None; otherwise this
        thread computes ``key``, while any other thread asking for it waits, then looks again."""
        found = _Found()
        while True:
            with self._lock:
                found.value = cached()
                if found.value is not None:
                    break
                busy = self._computing.get(key)
                if busy is None:
                    busy = self._computing[key] = threading.Event()
                    self._computers[key] = threading.get_ident()
                    found.owner = busy
                    break
                self._waiting[key] = self._waiting.get(key, 0) + 1
            if self.on_wait is not None:
                self.on_wait()
            busy.wait()
            with self._lock:
                self._waiting[key] -= 1
                if not self._waiting[key]:
                    del self._waiting[key]
        try:
            yield found
        finally:
            if found.owner is not None:
                with self._lock:
                    del self._computing[key], self._computers[key]
                found.owner.set()

    def awaited(self, thread: int) -> bool:
        """Whether some thread waits for a value that the thread of ident ``thread`` computes."""
        with self._lock:
            return any(self._waiting.get(key) for key, t in self._computers.items() if t == thread)

    def ahead(self, frames: list[Frame], variants: list[str], workers: int | None = None, layers: bool = False):
        """Yield ``(frame, results)`` for ``frames`` in order, ``results`` the :class:`FrameResult` of
        each of ``variants`` on it (not remembered), while ``workers`` background threads (default:
        one per core this process may use) compute the frames after it, at most ``2 * workers + 1`` frames ahead; with
        ``layers`` they also choose every block's predictions (:meth:`FrameResult.layer_predictions`).

        Meanwhile each torch operation runs on the thread that calls it (``torch.set_num_threads(1)``,
        restored afterwards): the work is split across frames instead of within operations, which
        pays for these small networks (an export's frames per second, docs/performance.md), and
        torch leaves Python's lock while it computes; the threads hand that lock over sooner
        meanwhile (:data:`model.detector.workers.FRAMES_SWITCH_INTERVAL_S`).

        With ``frame_processes`` (the constructor), ``workers`` forked processes of one torch
        thread each compute the frames instead, and this process only receives them: the same
        results, bit for bit, but for their priors, which come without the image features (what
        only the decoder reads). No Python lock is shared then (docs/performance.md)."""
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        # Every frame in flight (the one being yielded and 2 * workers + 1 ahead) keeps its priors
        # in the LRU, so that each frame's backbone runs once for all the variants.
        workers = max(1, min(workers or cores or 1, (PRIOR_FRAMES - 2) // 2))

        def compute(frame: Frame) -> dict[str, FrameResult]:
            results = {v: self.run(frame, v, remember=False) for v in variants}
            for result in results.values() if layers else ():
                for k in range(len(result.trace.layers)):
                    result.layer_predictions(k)
            return results

        if not (self.frame_processes and can_fork()):
            yield from threaded_frames(compute, frames, workers)
            return
        for variant in variants:
            self.model(variant)  # loaded here once, for every worker

        def forked(frame: Frame) -> dict[str, FrameResult]:  # sent back without the image features
            results = compute(frame)
            for result in results.values():
                result.priors = dataclasses.replace(result.priors, features=[])
            return results

        yield from forked_frames(forked, frames, workers)

    def priors(self, frame: Frame, what: WhatIf = WhatIf()) -> PriorOutputs:
        """The priors the decoder sees for ``frame`` under ``what``."""
        base = self.backbone_priors(frame)
        if what.oracle is not None:
            with self._lock:  # the knobs are the oracle's state
                self.oracle.knobs = what.oracle
                base = self.oracle.with_features(frame, base.features)
        return apply_what_ifs(base, frame.rig.camera_names, what)

    def run(
        self, frame: Frame, variant: str, what: WhatIf = WhatIf(), remember: bool = True, full: bool = False
    ) -> FrameResult:
        """Decoder output and trace of ``frame`` under ``variant`` and ``what`` (cached;
        ``remember=False`` leaves the cache as it was, for sweeps over many frames). ``full`` asks
        for the full trace (sampling locations and attention weights, :class:`LayerTrace`), which
        only a view of one query reads; a cached full result also serves the cheap request."""
        key = _result_key(frame, variant, what)

        def cached():
            result = self._results.get(key)
            return result if result is not None and (result.full or not full) else None

        with self._claim(("result",) + key, cached) as found:
            if found.value is not None:
                return _cache_hit(found.value)
            detector = self.model(variant)
            priors = self.priors(frame, what)
            start = time.perf_counter()
            outputs, trace = run_on_frame(detector, frame, priors, trace="full" if full else True)
            decoder_ms = 1000 * (time.perf_counter() - start)
            last = outputs[-1]
            match_gt, match_cost = self._match(frame, last)
            predictions = postprocess(last["logits"], last["boxes"], trace.origins)
            result = FrameResult(variant, priors, trace, predictions, match_gt, match_cost, decoder_ms)
            final = trace.layers[-1] if trace.layers else None
            if final is not None and torch.equal(final.scores, torch.sigmoid(last["logits"])):
                result.layer_memo[(len(trace.layers) - 1, True)] = predictions  # the same pairs
            if remember:
                with self._lock:
                    self._results.put(key, result)
            return result

    def peek(self, frame: Frame, variant: str, what: WhatIf = WhatIf()) -> FrameResult | None:
        """The cached result of ``frame`` under ``variant`` and ``what`` (:meth:`run`'s, sharing its
        trace), or None when there is none: nothing is computed."""
        with self._lock:
            found = self._results.get(_result_key(frame, variant, what))
        return None if found is None else _cache_hit(found)

    def evaluate(self, log: Log, variants: list[str], what: WhatIf = WhatIf(), progress=None) -> dict[str, dict]:
        """The one evaluation (:func:`evaluate_frames`) of each variant over every frame of ``log``
        under ``what``: its APs (:meth:`Evaluation.aps`: ``ap_bev_iou_0.1``, ``ap_centre_4m`` and
        ``ap_nuscenes``, each ``ap`` [C], the paper's with PR curves) and ``error_breakdown``
        (:meth:`Evaluation.breakdown`: each kind of error's dAP, by distance band).
        ``progress(done, total)`` is called after each frame."""
        found = evaluate_frames(log.frames, {v: self.frame_predictions(v, what) for v in variants}, progress=progress)
        return {v: evaluation.aps() | {"error_breakdown": evaluation.breakdown()} for v, evaluation in found.items()}

    def frame_predictions(self, variant: str, what: WhatIf = WhatIf()) -> Callable[[Frame], FramePredictions]:
        """``predict(frame)`` for :func:`evaluate_frames`: the kept predictions of ``variant`` under
        ``what`` (:meth:`run`, not remembered), with their queries and the queries' origins."""

        def predict(frame: Frame) -> FramePredictions:
            result = self.run(frame, variant, what, remember=False)
            p = result.predictions
            return FramePredictions(p["boxes"], p["scores"], p["classes"], p["queries"], result.trace.origins)

        return predict

    def _match(self, frame: Frame, last: dict) -> tuple[np.ndarray, np.ndarray]:
        """Per query: the frame box the training matcher pairs it with (-1: none) and the cost."""
        q = len(last["logits"])
        match_gt, match_cost = np.full(q, -1, np.int64), np.full(q, np.nan)
        targets = frame_targets(frame, TARGET_RANGE)
        rows = target_rows(frame, TARGET_RANGE)  # the frame boxes of the targets, in their order
        if len(rows) and q:
            cost = self._matcher.cost_matrix(last["logits"], last["boxes"], targets["classes"], targets["boxes"])
            pred, tgt = assign(cost)
            match_gt[pred.numpy()] = rows[tgt.numpy()]
            match_cost[pred.numpy()] = cost[pred, tgt].numpy()
        return match_gt, match_cost


def frames_and_results(inspection: Inspection | None, frames: list[Frame], variants: list[str], layers: bool = False):
    """``(frame, results)`` for each of ``frames``: :meth:`Inspection.ahead` with a model, and
    empty results without one (an export of the logs alone)."""
    if inspection is None or not variants:
        return ((frame, {}) for frame in frames)
    return inspection.ahead(frames, variants, layers=layers)
