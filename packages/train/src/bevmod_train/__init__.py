"""bevmod train: BEV-MODNet training."""
