"""bevmod eval: the paper's metrics, the IPM baseline and speed, written as a report a person reads.

```python
from bevmod_eval import EvalConfig, evaluate

report = evaluate(["run/best.pt", "front/best.pt"], "labels.mcap", "flow.h5", "report/", EvalConfig(drives="*_0005_*"))
report["comparison"]  # a row per checkpoint: variant, mIoU (moving, static), moving IoU, ..., fps
```
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bevmod-eval")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from bevmod_eval.evaluation import EvalConfig, evaluate

__all__ = ["EvalConfig", "__version__", "evaluate"]
