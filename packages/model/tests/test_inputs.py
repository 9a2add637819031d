import numpy as np
import torch

from bevmod_model.inputs import IMAGENET_MEAN, IMAGENET_STD, flow_tensor, rgb_tensor


def test_rgb_is_normalised_with_imagenets_statistics_at_the_input_size():
    image = np.zeros((375, 1242, 3), dtype=np.uint8)
    image[..., 1] = 255
    x = rgb_tensor(image, (832, 256))
    assert x.shape == (3, 256, 832)
    expected = [(0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0], (1 - IMAGENET_MEAN[1]) / IMAGENET_STD[1]]
    assert torch.allclose(x[:2, 100, 100], torch.tensor(expected))


def test_flow_in_image_sizes_means_the_same_at_every_resolution():
    small = np.broadcast_to(np.array([10.0, -5.0], dtype=np.float32), (50, 100, 2))
    large = np.broadcast_to(np.array([20.0, -10.0], dtype=np.float32), (100, 200, 2))
    a, b = flow_tensor(small, (64, 32)), flow_tensor(large, (64, 32))
    assert a.shape == (2, 32, 64)
    assert torch.allclose(a, b)
    assert torch.allclose(a[:, 0, 0], torch.tensor([0.1, -0.1]))
