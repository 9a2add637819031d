"""bevmod core: what every stage shares (KITTI readers, geometry, BEV grid, errors, artifacts)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bevmod-core")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from bevmod_core.errors import BevmodError, ConfigError, InputError, KittiFormatError, StaleArtifactError
from bevmod_core.grid import BEVGrid

__all__ = [
    "BEVGrid",
    "BevmodError",
    "ConfigError",
    "InputError",
    "KittiFormatError",
    "StaleArtifactError",
    "__version__",
]
