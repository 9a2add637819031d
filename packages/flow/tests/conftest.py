"""Make `flow_frames` importable by name, also in the worker processes the stage spawns (they inherit sys.path)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
