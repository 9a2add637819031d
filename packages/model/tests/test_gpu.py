"""The network's CUDA path against its CPU path: the same weights, the same logits (fp32), close in bf16 and fp16."""

import pytest
import torch

from bevmod_core.grid import BEVGrid
from bevmod_model import build_model

from .helpers import inputs, light_config

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (benchmarks/gpu_check.py runs it)"),
]
HEADS = [("bev", "learned"), ("bev", "ipm"), ("bev", "lift"), ("front", "none")]


def on_gpu(batch):
    return tuple(None if x is None else x.cuda() for x in batch)


@pytest.fixture
def strict_fp32():
    """TF32 off while a test runs, so that fp32 on the GPU means fp32."""
    saved = torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    yield
    torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = saved


@pytest.mark.parametrize(("head", "view"), HEADS)
def test_cuda_fp32_gives_the_cpus_logits(head, view, strict_fp32):
    config = light_config(head=head, view_transform=view, input_size=(1242, 375), grid=BEVGrid())
    model = build_model(config).eval()
    batch = inputs(config, batch=2)
    with torch.inference_mode():
        reference = model(*batch)
        logits = model.cuda()(*on_gpu(batch)).cpu()
    assert (logits - reference).abs().max() < 1e-3 * max(1.0, reference.abs().max().item())


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
@pytest.mark.parametrize(("head", "view"), HEADS)
def test_cuda_autocast_and_channels_last_stay_close_to_fp32(head, view, dtype):
    config = light_config(head=head, view_transform=view, input_size=(832, 256), grid=BEVGrid())
    model = build_model(config).eval().cuda()
    batch = on_gpu(inputs(config, batch=2))
    with torch.inference_mode():
        reference = model(*batch).float()
        with torch.autocast("cuda", dtype=dtype):
            fast = model.to(memory_format=torch.channels_last)(*batch)
    assert fast.dtype == dtype
    assert torch.isfinite(fast).all()
    assert (fast.float() - reference).abs().max() < 0.05 * reference.abs().max()
