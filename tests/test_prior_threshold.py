"""The Layers folder's score for the 2D priors drawn: the camera views draw only the boxes of at
least that score, the scene and the BEV only the rays through them, and the decoder still sees
every box (its result is the same one)."""

from __future__ import annotations

import dataclasses

import numpy as np

import inspector.frame_view as frame_view
from inspector.app import ClientView
from inspector.server import serve
from model.data.log import read_log
from model.detector.trace import FROM_RAY
from tests.conftest import free_port
from tests.support import SAMPLE_LOG, SHIPPED, server_client


def test_the_prior_boxes_drawn_are_those_above_the_score(monkeypatch):
    drawn = []
    original = frame_view.camera_layers

    def counting(cam, gt, classes, boxes, colors, prior_boxes=None, *rest):
        drawn.append(0 if prior_boxes is None else len(prior_boxes))
        return original(cam, gt, classes, boxes, colors, prior_boxes, *rest)

    monkeypatch.setattr(frame_view, "camera_layers", counting)
    srv = serve([SAMPLE_LOG], SHIPPED, host="127.0.0.1", port=free_port(), block=False)
    try:
        view = ClientView(server_client(srv), srv.shared)
        view.layers.prior_min_score.value = 0.5
        assert view.options().prior_min_score == 0.5  # the slider is the drawing's option
        frame = read_log(SAMPLE_LOG).frames[0]
        result = srv.shared.inspection.run(frame, view.state.variant)
        scores = np.concatenate([d.scores.numpy() for d in result.priors.detections])
        assert len(scores) and scores.min() < 0.5 <= scores.max()
        images = [frame.image(c) for c in frame.rig.camera_names]
        counts = {}
        for threshold in (0.0, 0.5):
            options = dataclasses.replace(frame_view.DrawOptions(), prior_min_score=threshold)
            drawn.clear()
            frame_view.camera_views(frame, images, images, frame_view.result_drawables(frame, result, options), options)
            counts[threshold] = sum(drawn)
        assert counts[0.0] == len(scores) and counts[0.5] == int((scores >= 0.5).sum()) < len(scores)
        assert srv.shared.inspection.run(frame, view.state.variant).trace is result.trace  # what it saw, unchanged
    finally:
        srv.stop()


def test_the_rays_drawn_are_those_through_the_prior_boxes_above_the_score():
    srv = serve([SAMPLE_LOG], SHIPPED, host="127.0.0.1", port=free_port(), block=False)
    try:
        frame = read_log(SAMPLE_LOG).frames[0]
        result = srv.shared.inspection.run(frame, "feat,loc")
        every = frame_view.result_drawables(frame, result, frame_view.DrawOptions())
        high = dataclasses.replace(frame_view.DrawOptions(), prior_min_score=0.5)
        thinned = frame_view.result_drawables(frame, result, high)
        origins = result.trace.origins
        on_ray = origins.kind.numpy() == FROM_RAY
        det = result.priors.detections
        sources = {(int(c), int(d)) for c, d in zip(origins.camera.numpy()[on_ray], origins.detection.numpy()[on_ray])}
        above = {(c, d) for c, d in sources if float(det[c].scores[d]) >= 0.5}
        assert len(every.rays) == len(sources) > len(thinned.rays) == len(above) > 0
        # Each ray kept starts at its camera and passes through its box's prior: the segments kept
        # are a subset of all of them.
        kept = {tuple(np.round(r.ravel(), 4)) for r in thinned.rays}
        assert kept <= {tuple(np.round(r.ravel(), 4)) for r in every.rays}
    finally:
        srv.stop()
