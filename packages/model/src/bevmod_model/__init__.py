"""bevmod model: the two-stream BEV-MODNet network, its variants, the IPM projection, checkpoints and prediction."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bevmod-model")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from bevmod_model.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from bevmod_model.config import OUTPUT_CHANNELS, ModelConfig
from bevmod_model.imagenet import load_imagenet
from bevmod_model.model import BEVModNet, build_model
from bevmod_model.predictor import Prediction, Predictor
from bevmod_model.record import ArtifactRef, TrainingRecord
from bevmod_model.runtime import choose_device

__all__ = [
    "OUTPUT_CHANNELS",
    "ArtifactRef",
    "BEVModNet",
    "Checkpoint",
    "ModelConfig",
    "Prediction",
    "Predictor",
    "TrainingRecord",
    "__version__",
    "build_model",
    "choose_device",
    "load_checkpoint",
    "load_imagenet",
    "save_checkpoint",
]
