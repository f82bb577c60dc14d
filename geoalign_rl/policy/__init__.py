"""The GeoAlign policy as TorchRL pieces: config, actor composition, flow-matching loss, processors, checkpoints."""
