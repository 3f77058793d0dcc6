"""Procedural scenes: "dead leaves" light fields with parallax and occlusion."""
from scenes.dead_leaves import DeadLeavesConfig, dead_leaves

__all__ = ["DeadLeavesConfig", "dead_leaves"]
