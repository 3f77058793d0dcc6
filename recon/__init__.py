"""Reconstruction: unrolled HQS networks, classical baselines, tiled inference, training, metrics."""
