"""GeoAlign-RL: state-guided spatial alignment for VLA policies, as a TorchRL framework."""

__version__ = "0.1.0"
