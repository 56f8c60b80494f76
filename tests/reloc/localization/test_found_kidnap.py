"""Kidnappings found in real data: a bag of real kitchen frames with a spliced jump that its odometry does not
see. ``localize`` must find the jump from ground truth and odometry (real recordings carry no kidnap flag) and
measure recovery from it."""

import numpy as np
import pytest
import torch

from reloc.config import ModelConfig
from reloc.localization.pipeline import LocalizeConfig, SampleSource, localize
from reloc.models import build_model
from reloc.models.base import PoseNormalization
from sequences import open_sequence
from sequences.geometry import invert_T
from sequences.mcap_bag import write_mcap
from sequences.splice import SplicedSequence

from ...sequences._helpers import KITCHEN, require

torch.set_num_threads(1)
FIRST, SECOND, N = range(0, 20), range(426, 446), 40  # then 20 frames 1.28 m and 25 deg away


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bag") / "kitchen_spliced.mcap"
    exact = open_sequence(require(KITCHEN / "seq-01"), odometry_noise=None)
    write_mcap(SplicedSequence(exact, [FIRST, SECOND], rate_hz=10.0), path, progress=False)
    return open_sequence(path)


def test_the_bag_holds_a_jump_its_odometry_does_not_see(bag):
    P = bag.poses_N44
    k = len(FIRST)
    D = invert_T(P[k - 1]) @ P[k]
    assert np.linalg.norm(D[:3, 3]) > 1.0  # 1.28 m, 25 deg
    assert not bag.kidnapped_N.any()  # no flag: only the data shows it
    odo = bag[k].T_prev_cur
    assert np.linalg.norm(odo[:3, 3]) < 0.1


def test_localize_finds_the_kidnapping_and_measures_recovery_from_it(bag):
    cfg = ModelConfig(backbone="resnet10", base_width=8, image_size=32, resize_size=32, hidden_dim=32,
                      embed_dim=32, decoder_depth=2, encoder_depth=2)
    torch.manual_seed(0)
    model = build_model("cvae", cfg, PoseNormalization.from_positions(bag.poses_N44[:, :3, 3])).eval()
    lcfg = LocalizeConfig(n_samples=50, seed=0)
    lcfg.filter = type(lcfg.filter)(n_particles=200)
    result = localize(bag, SampleSource(model, 50, seed=0), lcfg, progress=False)
    m = result.metrics
    assert m["kidnap_frames"] == [len(FIRST)] and m["kidnap_frames_found"] == [len(FIRST)]
    assert len(m["recovery_frames"]) == 1  # measured (None: an untrained model never recovers)
    assert any("found: the ground truth moved" in text for _, text in result.events)

    off = LocalizeConfig(n_samples=50, seed=0, kidnap_jump_m=0, kidnap_jump_deg=0)
    off.filter = lcfg.filter
    m_off = localize(bag, SampleSource(model, 50, seed=0), off, progress=False).metrics
    assert m_off["kidnap_frames"] == [] and m_off["recovery_frames"] == []
