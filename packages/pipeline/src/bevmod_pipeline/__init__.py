"""bevmod pipeline: the whole chain as one call (`bevmod demo`, `bevmod reproduce`) and `bevmod predict`.

```python
from bevmod_pipeline import DEMO, run_chain, predict

result = run_chain("demo/", DEMO)            # synth -> label -> flow -> train -> eval
result.report.comparison                     # a row per trained variant (bevmod_eval.schema)
predict("demo/runs/depth/best.pt", "kitti_raw/2011_09_26/2011_09_26_drive_0001_sync", "pred/")
```
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bevmod-pipeline")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from bevmod_pipeline.chain import DEMO, REPRODUCTION, ChainConfig, ChainResult, run_chain
from bevmod_pipeline.objects import DetectedObject, ObjectTracker, extract_objects
from bevmod_pipeline.predict import PredictSummary, predict

__all__ = [
    "DEMO",
    "REPRODUCTION",
    "ChainConfig",
    "ChainResult",
    "DetectedObject",
    "ObjectTracker",
    "PredictSummary",
    "__version__",
    "extract_objects",
    "predict",
    "run_chain",
]
