"""The two-stage RGB-D network of Sec. 3.1.

``smallobstacle.models.rednet(encoder="resnet50", num_classes=37)`` builds the RedNet-style
encoder-decoder (:mod:`smallobstacle.models.rednet`); :mod:`~smallobstacle.models.flow`
holds the flow network and Eq. 1's warp; :mod:`~smallobstacle.models.two_stage` joins
stage 1, the ROI and stage 2.
"""

from smallobstacle.models.rednet import RedNet, rednet

__all__ = ["RedNet", "rednet"]
