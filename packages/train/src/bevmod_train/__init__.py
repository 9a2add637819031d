"""bevmod train: BEV-MODNet training on a labels MCAP and its flow cache.

```python
from bevmod_train import preset, train

summary = train("labels.mcap", "flow.h5", "run/", preset("tiny", val_drives=("*_0004_sync",)))
```
"""

from bevmod_train.config import PRESETS, RECOMMENDED, VARIANTS, TrainConfig, preset
from bevmod_train.ranger import Ranger
from bevmod_train.run import load_run_config, train

__all__ = ["PRESETS", "RECOMMENDED", "VARIANTS", "Ranger", "TrainConfig", "load_run_config", "preset", "train"]
