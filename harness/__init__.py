"""rtbench harness: scenes, camera, BVH builders, comparison, experiments, reports."""

__version__ = "0.1.0"
