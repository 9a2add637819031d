"""bevmod synth: synthetic drives in the exact KITTI raw layout, with a ground-truth sidecar."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bevmod-synth")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from bevmod_synth.config import SynthConfig, parse_size
from bevmod_synth.generate import GROUND_TRUTH, DriveSummary, SynthSummary, generate

__all__ = ["GROUND_TRUTH", "DriveSummary", "SynthConfig", "SynthSummary", "__version__", "generate", "parse_size"]
