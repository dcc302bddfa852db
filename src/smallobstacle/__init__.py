"""smallobstacle: small obstacle avoidance from RGB-D semantic segmentation.

An implementation of Hua, Nan & Lian, "Small Obstacle Avoidance Based on RGB-D
Semantic Segmentation" (2019). See docs/architecture.md for the map.
"""

__version__ = "0.1.0"
