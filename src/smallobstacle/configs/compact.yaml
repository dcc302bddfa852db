# Back half (Sec. 3.3-3.4): the paper's coefficients.
postprocess:
  k1: 0.0125        # 1/80, closing
  k2: 0.0208333333  # 1/48, erosion
  k3: 0.015625      # 1/64, dilation
planning:
  alpha: 0.0416666667  # 1/24, T = alpha * w
  destination: reachable
  mu_r: 1.0     # only mu_a / mu_r matters (see PlanningConfig)
  mu_a: 100.0
  step_px: 8.0
  max_iters: 400
  robot_width_m: 0.5
  robot_width_fraction: 0.03125  # 1/32 of w (20 px at 640) < alpha, see PlanningConfig
  rotate_deg: 15.0
# Network for 2 CPU cores: ResNet-18 both stages with a slim RedNet-style decoder at 256x192,
# chosen by `smallobstacle bench model --backend onnxruntime` (2 shared cores, load ~2.7):
# 320x240 161 ms/frame (6.2 FPS), 256x192 95-100 ms (10.0-10.6 FPS), 224x160 72-92 ms;
# 16.0 GFLOP per frame (both stages + flow). 256x192 is 4:3 and a multiple of 32 (no padding).
# A 5 cm obstacle at 3 m: 525 * (256/640) * 0.05 / 3 = 3.5 px wide (8.75 px at 640x480).
model:
  scene: indoor            # stage-1 classes: smallobstacle.labels.SCENE_CLASSES (6 indoor)
  width: 256
  height: 192
  max_depth: 10.0          # metres mapped to 1.0 (smallobstacle.preprocess)
  fusion: sum              # f_RGB + f_D, element-wise
  backbone_weights: null   # ImageNet init: null, a torchvision .pth/.safetensors, or hub
  stage1:
    encoder: resnet18
    decoder_channels: [128, 64, 64, 32, 32]   # widths at strides 32, 16, 8, 4, 2
    decoder_blocks: [1, 1, 1, 1, 1]           # residual blocks per decoder stage
  stage2:
    encoder: resnet18
    decoder_channels: [128, 64, 64, 32, 32]
    decoder_blocks: [1, 1, 1, 1, 1]
  flow:                    # Eq. 1 propagation (smallobstacle.models.flow.FlowConfig)
    enabled: true          # false: stage 1 is plain RedNet (no flow network)
    width: 24              # light FlowNetS-style net: 0.46 M params, 0.7 GFLOP at 320x240
    input_scale: 0.5       # the two RGB frames are read at 1/2; flow comes out at 1/4
    scene_cut: 0.15        # no propagation if mean |I_c - warp(I_p)| (0-1 intensity) > this
