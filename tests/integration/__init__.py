"""The package with its clients and as a whole: SB3, RLlib, TorchRL, notebooks, CLI, packaging, sweeps."""
