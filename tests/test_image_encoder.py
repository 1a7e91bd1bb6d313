"""CNN-GN's image encoder: shapes, its errors, and that its auxiliary step learns where the target is."""

import numpy as np
import pytest
import torch

from gnnpolicy.envs.reach import PlanarReachEnv
from gnnpolicy.nn import ImageEncoder, TargetHead
from gnnpolicy.training.reach_encoder import EncoderStep


def test_shapes_and_the_papers_flattened_size():
    encoder = ImageEncoder(image_size=100)
    assert encoder.flat_size == 7744  # 16 x 22 x 22, as Oliva et al. state it
    assert encoder(torch.rand(2, 3, 1, 100, 100)).shape == (2, 3, 128)
    assert TargetHead()(torch.rand(5, 128)).abs().max() <= 1
    with pytest.raises(ValueError, match=r"reads images \[..., 1, 100, 100\] \(channels first"):
        encoder(torch.rand(4, 100, 100, 1))


def test_the_auxiliary_step_learns_where_the_target_is(gl):
    torch.manual_seed(0)
    env = PlanarReachEnv(image_size=64)
    rng = np.random.default_rng(0)
    images, targets = [], []
    for i in range(300):  # random targets and random arm poses
        env.reset(seed=i)
        env.set_state(rng.uniform(-np.pi, np.pi, 2), np.zeros(2))
        images.append(env.pixels())
        targets.append(env.target / sum(env.links))  # normalised to [-1, 1]
    env.close()
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255
    y = torch.from_numpy(np.stack(targets)).float()
    train, held_out = slice(0, 220), slice(220, 300)
    mean_predictor = ((y[held_out] - y[train].mean(0)) ** 2).mean().item()
    step = EncoderStep(ImageEncoder(image_size=64), TargetHead())
    before = [p.clone() for p in step.encoder.parameters()]
    for _ in range(200):
        index = torch.randint(0, 220, (32,))
        step(x[index], y[index])
    assert any(not torch.equal(a, b) for a, b in zip(before, step.encoder.parameters()))
    assert step.error(x[held_out], y[held_out]) < 0.25 * mean_predictor
