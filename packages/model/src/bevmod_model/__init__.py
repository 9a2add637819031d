"""bevmod model: the two-stream BEV-MODNet network, its variants, the IPM projection and checkpoints."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bevmod-model")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from bevmod_model.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from bevmod_model.model import OUTPUT_CHANNELS, BEVModNet, ModelConfig, build_model, load_imagenet

__all__ = [
    "OUTPUT_CHANNELS",
    "BEVModNet",
    "Checkpoint",
    "ModelConfig",
    "__version__",
    "build_model",
    "load_checkpoint",
    "load_imagenet",
    "save_checkpoint",
]
