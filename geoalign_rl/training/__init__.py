"""Behaviour cloning with the flow-matching loss: config presets, augmentation, the resumable trainer."""
