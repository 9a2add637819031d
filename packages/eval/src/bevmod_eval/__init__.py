"""bevmod eval: the paper's metrics, the IPM baseline and speed, written as a report a person reads.

```python
from bevmod_eval import EvalConfig, evaluate

report = evaluate(["run/best.pt", "front/best.pt"], "labels.mcap", "flow.h5", "report/", EvalConfig(drives="*_0005_*"))
report.comparison  # a row per checkpoint: variant, mIoU (moving, static), moving IoU, ..., fps (bevmod_eval.schema)
```
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bevmod-eval")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from bevmod_eval.evaluation import EvalConfig, evaluate
from bevmod_eval.report import read_report
from bevmod_eval.schema import Report

__all__ = ["EvalConfig", "Report", "__version__", "evaluate", "read_report"]
