"""The Model folder's widgets follow the state without drawing twice: a prior's checkbox that
switches to a decoder of another depth moves the layer slider to that decoder's last block, and the
slider's own callback then finds nothing to change."""

from __future__ import annotations

import dataclasses

import torch

from inspector.app import ClientView
from inspector.server import serve
from model.checkpoint import save_checkpoint
from model.detector.decoder import DETECTOR_KIND, PriorDETR3D
from model.detector.zoo import detector_path
from tests.conftest import free_port, small_config, write_small_zoo
from tests.support import server_client


def test_a_toggle_to_a_decoder_of_another_depth_draws_once(tiny_log, tmp_path):
    zoo = write_small_zoo(tmp_path / "zoo", ("feat,loc,query",))
    shallow = dataclasses.replace(small_config("feat,loc"), num_layers=2)  # the other has three blocks
    torch.manual_seed(1)
    save_checkpoint(detector_path(zoo, "feat,loc"), DETECTOR_KIND, shallow, PriorDETR3D(shallow).state_dict())
    srv = serve([str(tiny_log)], zoo, host="127.0.0.1", port=free_port(), block=False)
    try:
        view = ClientView(server_client(srv), srv.shared)
        assert view.state.variant == "feat,loc,query"
        panel = view.model_panel
        draws = []
        original = view.draw_model
        view.draw_model = lambda: (draws.append(view.state.variant), original())
        for variant, blocks in (("feat,loc", 2), ("feat,loc,query", 3)):
            draws.clear()
            box = panel.prior_boxes["query"]
            box.value = not box.value  # the user's click: the checkbox's callback switches variant
            assert view.state.variant == variant
            assert draws == [variant]  # one drawing, of the new variant
            assert (panel.layer_slider.max, panel.layer_slider.value) == (blocks, blocks)
            assert view.state.layer % blocks == blocks - 1  # the last block
        panel.layer_slider.value = 1  # a block of its own is drawn
        assert view.state.layer == 0 and len(draws) == 2
        view.set_layer(0)  # the block shown: nothing to draw
        assert len(draws) == 2
        view.set_layer(-1)  # the last block, drawn
        assert len(draws) == 3
    finally:
        srv.stop()
