"""bevmod flow: optical flow of every labelled frame, computed once and cached in HDF5.

```python
from bevmod_flow import FlowConfig, compute_flow, flow_cache, flow_to_rgb
from bevmod_core.flowcache import FlowCacheReader

flow = compute_flow(prev_rgb, next_rgb, FlowConfig(backend="dis", preset="medium"))
flow_cache("labels.mcap", "flow.h5", FlowConfig(scale=0.5), workers=4)
with FlowCacheReader("flow.h5") as cache:
    field = cache.flow("2011_09_26_drive_0001_sync", 5)  # from frame 4 to frame 5
```
"""

from bevmod_flow.backends import (
    BACKENDS,
    DEFAULT_BACKEND,
    DISFlow,
    FarnebackFlow,
    FlowBackend,
    FlowConfig,
    compute_flow,
    register_backend,
)
from bevmod_flow.colour import flow_to_rgb
from bevmod_flow.middlebury import endpoint_error, read_flo, write_flo
from bevmod_flow.plan import FrameSource, Shard
from bevmod_flow.stage import FlowCacheSummary, flow_cache, flow_cache_from

__all__ = [
    "BACKENDS",
    "DEFAULT_BACKEND",
    "DISFlow",
    "FarnebackFlow",
    "FlowBackend",
    "FlowCacheSummary",
    "FlowConfig",
    "FrameSource",
    "Shard",
    "compute_flow",
    "endpoint_error",
    "flow_cache",
    "flow_cache_from",
    "flow_to_rgb",
    "read_flo",
    "register_backend",
    "write_flo",
]
