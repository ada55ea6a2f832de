"""Offline learning: dataset storage, training, metrics, evaluation and shipping a
checkpoint. Imports `policies`, `bridge` and `robots`; nothing robot-side imports it."""
