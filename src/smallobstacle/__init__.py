"""smallobstacle: small obstacle avoidance from RGB-D semantic segmentation.

An implementation of Hua, Nan & Lian, "Small Obstacle Avoidance Based on RGB-D
Semantic Segmentation" (2019). See docs/architecture.md for the map.
"""

__version__ = "0.1.0"

__all__ = ["Pipeline", "__version__"]


def __getattr__(name: str):
    """``from smallobstacle import Pipeline`` without importing the pipeline (and OpenCV)
    for every command that only needs the version."""
    if name == "Pipeline":
        from smallobstacle.pipeline import Pipeline

        return Pipeline
    if name == "models":  # ``import smallobstacle; smallobstacle.models.rednet(...)``
        import importlib

        return importlib.import_module("smallobstacle.models")
    raise AttributeError(f"module 'smallobstacle' has no attribute {name!r}")
