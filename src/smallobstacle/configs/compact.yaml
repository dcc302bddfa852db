# Back half (Sec. 3.3-3.4): the paper's coefficients.
postprocess:
  k1: 0.0125        # 1/80, closing
  k2: 0.0208333333  # 1/48, erosion
  k3: 0.015625      # 1/64, dilation
planning:
  alpha: 0.0416666667  # 1/24, T = alpha * w
  destination: reachable   # Eqs. 9-12 on the road 4-connected to the robot (beyond the paper)
  mu_r: 1.0     # only mu_a / mu_r matters (see PlanningConfig)
  mu_a: 100.0
  step_px: 8.0
  max_iters: 400
  robot_width_m: 0.5
  robot_width_fraction: 0.03125  # 1/32 of w (20 px at 640) < alpha, see PlanningConfig
  rotate_deg: 15.0
# Network (Sec. 3.1, 4.1) sized for two CPU cores: MobileNetV3-Small stage 1 (it only finds
# the road), MobileNetV3-Large stage 2 (the small obstacles), narrow decoders, 320x240.
# Why these, with the measurements behind the choice: docs/benchmarks.md.
model:
  scene: indoor            # stage-1 classes: smallobstacle.labels.SCENE_CLASSES (6 indoor)
  width: 320
  height: 240              # padded to 256 inside the network (a multiple of 32)
  max_depth: 10.0          # metres mapped to 1.0 (smallobstacle.preprocess)
  fusion: sum              # f_RGB + f_D, element-wise
  backbone_weights: null   # ImageNet init: null, a torchvision .pth/.safetensors, or hub
  stage1:
    encoder: mobilenet_v3_small
    decoder_channels: [96, 48, 32, 24, 16]    # widths at strides 32, 16, 8, 4, 2
    decoder_blocks: [1, 1, 1, 1, 1]           # residual blocks per decoder stage
  stage2:
    encoder: mobilenet_v3_large
    decoder_channels: [96, 48, 32, 24, 16]
    decoder_blocks: [1, 1, 1, 1, 1]
  flow:                    # Eq. 1 propagation (smallobstacle.models.flow.FlowConfig)
    enabled: true          # false: stage 1 is plain RedNet (no flow network)
    width: 24              # light FlowNetS-style net: 0.45 M params (width 16: ~2 ms faster)
    input_scale: 0.5       # the two RGB frames are read at 1/2; flow comes out at 1/4
    scene_cut: 0.15        # no propagation if mean |I_c - warp(I_p)| (0-1 intensity) > this
