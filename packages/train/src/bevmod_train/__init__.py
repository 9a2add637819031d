"""bevmod train: BEV-MODNet training on a labels MCAP and its flow cache.

```python
from bevmod_train import preset, train

result = train("labels.mcap", "flow.h5", "run/", preset("tiny", val_drives=("*_0004_sync",)))
print(result.status, result.best)
```

A configuration from layers (a TOML file, ``section.field=value`` overrides), as ``bevmod train --config --set``:

```python
from bevmod_train import configure, parse_sets, read_config_file

config = configure(read_config_file("run.toml"), parse_sets(["lr=2e-3", "model.encoder_width=32"]))
```
"""

from bevmod_train.config import PRESETS, RECOMMENDED, VARIANTS, TrainConfig, preset
from bevmod_train.ranger import Ranger
from bevmod_train.result import EpochScore, TrainingResult
from bevmod_train.run import load_run_config, train
from bevmod_train.settings import configure, parse_sets, read_config_file, write_config_file

__all__ = [
    "PRESETS",
    "RECOMMENDED",
    "VARIANTS",
    "EpochScore",
    "Ranger",
    "TrainConfig",
    "TrainingResult",
    "configure",
    "load_run_config",
    "parse_sets",
    "preset",
    "read_config_file",
    "train",
    "write_config_file",
]
