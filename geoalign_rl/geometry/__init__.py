"""The GEP geometry branch outside the model: RGB-D data, SiLog post-training, depth metrics, feature cache."""
