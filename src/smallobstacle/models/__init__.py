"""The two-stage RGB-D network of Sec. 3.1.

``smallobstacle.models.rednet(encoder="resnet50", num_classes=37)`` builds the RedNet-style
encoder-decoder (:mod:`smallobstacle.models.rednet`);
``smallobstacle.models.efficientnet_lite("lite0", pretrained=True)`` the ImageNet
EfficientNet-Lite classifier whose stages serve as an encoder
(:mod:`smallobstacle.models.efficientnet`); :mod:`~smallobstacle.models.flow`
holds the flow network and Eq. 1's warp; :mod:`~smallobstacle.models.two_stage` joins
stage 1, the ROI and stage 2.

``rednet`` is exported under its module's name, so ``smallobstacle.models.rednet`` is
the function (``from smallobstacle.models.rednet import ...`` still reaches the module);
the EfficientNet-Lite module is ``efficientnet``, so that ``efficientnet_lite`` names only
the function.
"""

from smallobstacle.models.efficientnet import EfficientNetLite, efficientnet_lite
from smallobstacle.models.rednet import RedNet, rednet

__all__ = ["EfficientNetLite", "RedNet", "efficientnet_lite", "rednet"]
