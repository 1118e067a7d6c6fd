"""The one evaluation of frames (docs/metrics.md). Every figure of detection quality goes through
:func:`evaluate_frames`, whichever detector made the predictions and whoever asks (``priorlens
eval`` of a checkpoint or of a results file, the report, the inspector's Metrics tab, the
diagnosis, the failure index), so they cannot disagree on what counts.

In: frames, and per detector a way to get each frame's predictions (:class:`FramePredictions`).
Out, per detector, an :class:`Evaluation`: each frame's truth (:mod:`model.detector.truth`),
what became of its predictions (matched at BEV IoU 0.1 and at 4 m, each false positive's kind:
:func:`model.detector.failures.frame_failures`), the paper's two APs and nuScenes' AP
(:mod:`model.detector.metrics3d`), the AP per distance band, and what each kind of error costs
(:mod:`model.detector.error_breakdown`).

:func:`evaluate_detector` adds what only a decoder's queries show: the smearing measure
(:mod:`model.detector.smearing`) and the coverage of the reference points.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import torch
from tqdm import tqdm

from model.classes import CLASS_NAMES
from model.data.log import Frame, Log
from model.detector.error_breakdown import breakdown_of, frame_ap_rows
from model.detector.failures import frame_failures
from model.detector.interface import Detector, camera_tensors, run_on_frame
from model.detector.metrics3d import MAX_RANGE, ap_bev_iou, nuscenes_aps, paper_aps
from model.detector.postprocess import postprocess
from model.detector.smearing import smearing_count, smearing_queries
from model.detector.trace import DecoderTrace, QueryOrigins
from model.detector.truth import FrameTruth, Predictions, frame_truth


@dataclass(frozen=True)
class DetectorRun:
    """A detector's forward pass on one frame (:func:`run_on_frame`), for the callers that look
    past its predictions: ``outputs`` per block, its ``trace``, the ``cameras`` it ran with."""

    outputs: list[dict]
    trace: DecoderTrace
    cameras: dict[str, torch.Tensor]


@dataclass(frozen=True)
class FramePredictions:
    """One detector's kept predictions on one frame: ``boxes`` [N, 7] (ego frame, metres,
    radians), ``scores`` [N], ``classes`` [N]; ``queries`` [N] the query each came from and
    ``origins`` the queries' provenance (None: a detector without queries, a results file);
    ``rays`` [R, 4] the rays its location priors cast (:func:`model.detector.failures.prior_rays`;
    None: none to speak of); ``run`` the forward pass they came from, where it ran here."""

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    queries: np.ndarray | None = None
    origins: QueryOrigins | None = None
    rays: np.ndarray | None = None
    run: DetectorRun | None = None

    @property
    def scored(self) -> Predictions:
        """``(boxes, scores, classes)``: what the APs score."""
        return self.boxes, self.scores, self.classes


@dataclass
class FrameEvaluation:
    """One frame under one detector: its truth and the detector's predictions; what became of
    them is computed on first use. ``position``: the frame's place among the frames evaluated (the
    AP ranks equal scores in this order)."""

    position: int
    frame: Frame
    truth: FrameTruth
    predictions: FramePredictions

    @cached_property
    def outcomes(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """The object rows and the prediction rows of :func:`frame_failures`: each object found or
        missed at BEV IoU 0.1 and at 4 m, each prediction a true positive or a false positive of a
        kind (the failure index's rows)."""
        p = self.predictions
        return frame_failures(self.frame, self.truth, p.scored, p.queries, p.origins, p.rays)

    @cached_property
    def matches(self) -> dict[str, np.ndarray]:
        """The frame's rows of the error breakdown (:func:`frame_ap_rows`)."""
        objects, rows = self.outcomes
        return frame_ap_rows(self.truth, self.predictions.scored, objects, rows)


@dataclass
class Evaluation:
    """One detector over a set of frames, in their order (a frame the caller skipped is not
    among them)."""

    frames: list[FrameEvaluation] = field(default_factory=list)

    @property
    def truths(self) -> list[FrameTruth]:
        return [f.truth for f in self.frames]

    @property
    def predictions(self) -> list[Predictions]:
        return [f.predictions.scored for f in self.frames]

    def aps(self) -> dict[str, dict]:
        """``ap_bev_iou_0.1`` and ``ap_centre_4m`` (:func:`model.detector.metrics3d.ap_3d`'s
        dicts: ``ap`` [C], PR curves) on the paper's truth, and ``ap_nuscenes`` (``ap`` [C],
        ``by_distance``) on the benchmark's."""
        paper = [(t.boxes, t.classes) for t in self.truths]
        benchmark = [t.benchmark for t in self.truths]
        return paper_aps(self.predictions, paper) | {"ap_nuscenes": nuscenes_aps(self.predictions, benchmark)}

    def breakdown(self) -> dict[str, dict[str, np.ndarray]]:
        """What each kind of error costs, by distance band: ``{split: {"ap" or kind: [C]}}``
        (:func:`model.detector.error_breakdown.breakdown_of`, the failure index's figures)."""
        return breakdown_of([f.matches for f in self.frames])

    def band_aps(self, bands: Sequence[tuple[float, float]], margin: float) -> list[np.ndarray]:
        """The AP at BEV IoU 0.1 per class ``[C]`` on each distance band (:func:`band_aps`)."""
        return band_aps(self.predictions, [(t.boxes, t.classes) for t in self.truths], bands, margin)


def ap_figures(aps: dict[str, dict]) -> dict[str, dict[str, float]]:
    """Each AP of :meth:`Evaluation.aps` per class name, for JSON and tables:
    ``{"ap_bev_iou_0.1": {"vehicle": ..., "human": ...}, ...}``."""
    return {key: {name: float(found["ap"][c]) for c, name in enumerate(CLASS_NAMES)} for key, found in aps.items()}


def evaluate_frames(
    frames: Sequence[Frame],
    detectors: Mapping[str, Callable[[Frame], FramePredictions]],
    on_frame: Callable[[dict[str, FrameEvaluation]], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    skip: tuple[type[Exception], ...] = (),
    on_skip: Callable[[Frame, Exception], None] | None = None,
    keep: bool = True,
) -> dict[str, Evaluation]:
    """Each of ``detectors`` (name -> ``predict(frame)``) on every frame of ``frames``: name ->
    its :class:`Evaluation`.

    Frame after frame, every detector on a frame before the next (a backbone the detectors share
    runs once per frame), all scored against one truth per frame. ``on_frame`` receives each
    frame's :class:`FrameEvaluation` of every detector, by name, as soon as they are made;
    ``progress(done, total)`` is called after each frame. A frame on which a detector or
    ``on_frame`` raises one of ``skip`` is left out for every detector and handed to
    ``on_skip(frame, error)``; any other error propagates. Without ``keep`` the evaluations hold
    no frame (``on_frame`` has taken what it needs of each): memory stays that of one frame,
    however long the log."""
    out = {name: Evaluation() for name in detectors}
    for position, frame in enumerate(frames):
        try:
            truth = frame_truth(frame)
            scored = {
                name: FrameEvaluation(position, frame, truth, predict(frame)) for name, predict in detectors.items()
            }
            if on_frame is not None:
                on_frame(scored)
        except skip as e:
            if on_skip is not None:
                on_skip(frame, e)
        else:
            for name, found in scored.items() if keep else ():
                out[name].frames.append(found)
        if progress is not None:
            progress(position + 1, len(frames))
    return out


def detector_predictions(
    detector: Detector, priors_of, trace: bool | str = True
) -> Callable[[Frame], FramePredictions]:
    """``predict(frame)`` for :func:`evaluate_frames`: ``detector`` run on the frame with the priors
    ``priors_of(frame)`` (:func:`run_on_frame`, its trace: True, or ``"full"`` with the sampling
    locations and weights) and post-processed (:func:`postprocess`), the run kept beside."""
    cameras_of: dict[int, dict] = {}  # per rig: the camera tensors are the same for its frames

    def predict(frame: Frame) -> FramePredictions:
        if id(frame.rig) not in cameras_of:
            cameras_of[id(frame.rig)] = camera_tensors(frame.rig)
        cameras = cameras_of[id(frame.rig)]
        outputs, found = run_on_frame(detector, frame, priors_of(frame), trace=trace, cameras=cameras)
        p = postprocess(outputs[-1]["logits"], outputs[-1]["boxes"], found.origins)
        run = DetectorRun(outputs, found, cameras)
        return FramePredictions(p["boxes"], p["scores"], p["classes"], p["queries"], found.origins, run=run)

    return predict


def results_predictions(found: dict) -> Callable[[Frame], FramePredictions]:
    """``predict(frame)`` for :func:`evaluate_frames` of predictions read from a file: ``found``
    maps ``(log folder, frame index)`` to ``(boxes [N, 7], scores [N], classes [N])``
    (:func:`model.data.nuscenes.results.read_results`); a frame without an entry has none."""
    empty = (np.zeros((0, 7)), np.zeros(0), np.zeros(0, np.int64))
    return lambda frame: FramePredictions(*found.get((str(frame.log_dir), frame.index), empty))


def band_aps(
    predictions: list[Predictions],
    truths: list[tuple[np.ndarray, np.ndarray]],
    bands: Sequence[tuple[float, float]],
    margin: float,
) -> list[np.ndarray]:
    """AP at BEV IoU 0.1 per class ``[C]`` for each band ``(lo, hi)`` of ``bands`` (BEV metres):
    the paper's AP on the objects of the band, the ground truth within ``margin`` metres outside
    its edges ignored (a prediction matched to it counts neither way), the predictions more than
    ``margin`` outside it left out. ``predictions`` per frame ``(boxes [N, 7], scores [N],
    classes [N])``, ``truths`` per frame ``(boxes [M, 7], classes [M])``."""
    out = []
    for lo, hi in bands:
        kept_preds, kept_truths = [], []
        for (boxes, scores, classes), (gt_boxes, gt_classes) in zip(predictions, truths, strict=True):
            rp, rg = np.hypot(boxes[:, 0], boxes[:, 1]), np.hypot(gt_boxes[:, 0], gt_boxes[:, 1])
            p = (rp >= lo - margin) & (rp < hi + margin)
            g = (rg >= lo - margin) & (rg < hi + margin)
            kept_preds.append((boxes[p], scores[p], classes[p]))
            kept_truths.append((gt_boxes[g], gt_classes[g], ~((rg[g] >= lo) & (rg[g] < hi))))
        out.append(ap_bev_iou(kept_preds, kept_truths)["ap"])
    return out


# --- what only a decoder's queries show ---------------------------------------------------------


def coverage_distances(reference: np.ndarray, gt_boxes: np.ndarray) -> np.ndarray:
    """BEV distance ``[M]`` (metres) from each true object to its nearest reference point [Q, 3]."""
    if not len(gt_boxes):
        return np.zeros(0)
    if not len(reference):
        return np.full(len(gt_boxes), np.inf)
    d = np.hypot(gt_boxes[:, None, 0] - reference[None, :, 0], gt_boxes[:, None, 1] - reference[None, :, 1])
    return d.min(axis=1)


@dataclass
class _QueryMeasures:
    """The smearing and coverage figures of :func:`evaluate_detector`, summed frame by frame."""

    smeared: int = 0
    confident: int = 0
    smeared_queries: int = 0
    queries: int = 0
    coverage: dict[str, list[float]] = field(default_factory=lambda: {name: [] for name in CLASS_NAMES})

    def add(self, found: FrameEvaluation) -> None:
        run, p = found.predictions.run, found.predictions
        gt_boxes, gt_classes = found.truth.boxes, found.truth.classes
        centres = run.cameras["T_ego_cam"][:, :3, 3].numpy()
        s, c = smearing_count(
            {"boxes": p.boxes, "scores": p.scores, "classes": p.classes}, gt_boxes, gt_classes, centres
        )
        self.smeared, self.confident = self.smeared + s, self.confident + c
        smear = smearing_queries(run.outputs[-1]["boxes"][:, :3].numpy(), gt_boxes, centres)
        self.smeared_queries, self.queries = self.smeared_queries + int(smear.sum()), self.queries + len(smear)
        near = np.hypot(gt_boxes[:, 0], gt_boxes[:, 1]) <= MAX_RANGE
        dist = coverage_distances(run.trace.initial_reference.numpy(), gt_boxes[near])
        for cls, d in zip(gt_classes[near], dist):
            self.coverage[CLASS_NAMES[int(cls)]].append(float(d))


def _finite(value) -> float | None:
    """A figure for JSON: NaN (a class without ground truth in that band) as None."""
    return float(value) if np.isfinite(value) else None


def evaluate_detector(model: Detector, logs: list[Log], priors_of, progress: bool = False, on_trace=None) -> dict:
    """Figures of a decoder on every frame of ``logs`` (:func:`evaluate_frames`), with the
    smearing and coverage of its queries; ``priors_of(frame)`` gives its priors. ``on_trace(frame,
    trace)``, when given, receives each frame's full :class:`DecoderTrace` (sampling locations and
    weights too)."""
    frames = [fr for log in logs for fr in log.frames]
    measures, dumps = _QueryMeasures(), []

    def on_frame(scored: dict[str, FrameEvaluation]) -> None:
        found = scored["decoder"]
        if on_trace:
            on_trace(found.frame, found.predictions.run.trace)
        measures.add(found)
        p, t = found.predictions, found.truth
        dumps.append(
            {
                "log": found.frame.log_dir.name,
                "frame": found.frame.index,
                "predictions": {"boxes": p.boxes.tolist(), "scores": p.scores.tolist(), "classes": p.classes.tolist()},
                "ground_truth": {"boxes": t.boxes.tolist(), "classes": t.classes.tolist()},
            }
        )

    predict = detector_predictions(model, priors_of, trace="full" if on_trace else True)
    with tqdm(total=len(frames), unit="frame", desc="eval", disable=not progress, leave=False) as bar:
        evaluation = evaluate_frames(frames, {"decoder": predict}, on_frame, lambda done, total: bar.update())
    evaluation = evaluation["decoder"]
    num_gt = sum(int((np.hypot(t.boxes[:, 0], t.boxes[:, 1]) <= MAX_RANGE).sum()) for t in evaluation.truths)
    aps = evaluation.aps()
    ap_iou = aps["ap_bev_iou_0.1"]
    return {
        "frames": len(frames),
        **ap_figures(aps),
        # each kind of error's dAP at BEV IoU 0.1, by distance band (model/detector/error_breakdown.py)
        "error_breakdown": {
            split: {k: {n: _finite(v[c]) for c, n in enumerate(CLASS_NAMES)} for k, v in by_kind.items()}
            for split, by_kind in evaluation.breakdown().items()
        },
        "pr_bev_iou_0.1": {
            n: {"recall": ap_iou["recall"][c].tolist(), "precision": ap_iou["precision"][c].tolist()}
            for c, n in enumerate(CLASS_NAMES)
        },
        "smearing": {
            "smeared": measures.smeared,
            "confident": measures.confident,
            "per_object": measures.smeared / max(num_gt, 1),
        },
        "smearing_queries": {
            "smeared": measures.smeared_queries,
            "queries": measures.queries,
            "per_object": measures.smeared_queries / max(num_gt, 1),
            "fraction": measures.smeared_queries / max(measures.queries, 1),
        },
        "coverage_m": {
            n: {
                "median": float(np.median(v)) if v else float("nan"),
                "within_2m": float(np.mean(np.array(v) <= 2.0)) if v else float("nan"),
                "within_4m": float(np.mean(np.array(v) <= 4.0)) if v else float("nan"),
            }
            for n, v in measures.coverage.items()
        },
        "predictions": dumps,
    }
