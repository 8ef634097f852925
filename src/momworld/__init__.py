"""MomWorld: a momentum-aware latent world model for long-horizon driving planning."""

__version__ = "0.1.0"
