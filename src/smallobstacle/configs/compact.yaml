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
# Network for 2 CPU cores, chosen by measurement (`smallobstacle bench model --config C
# --backend onnxruntime --runs 30`, 2 threads, random weights; median over 3-8 runs on the
# 2-core machine with no other benchmark running): MobileNetV3-Small stage 1 (it only finds
# the road), MobileNetV3-Large stage 2 (the small obstacles), narrow decoders, 320x240.
#   this config                  67 ms/frame (14.9 FPS; runs 65-86 ms), 71 ms with one core
#                                busy; 8.8 M params; 5 cm at 3 m / 5 m = 4.4 / 2.6 px
#   MobileNetV3-S/S 384x288      78 ms (12.9 FPS; runs 57-88 ms): 5.25 / 3.15 px
#   MobileNetV3-S/L 384x288      93 ms (10.8 FPS); 448x336 (S/S) 90 ms (11.2 FPS)
#   MobileNetV3-L/L 256x192      56 ms (17.9 FPS): 3.5 / 2.1 px; S/S 256x192 34-38 ms (~28 FPS)
#   ResNet-18 both, decoder [128, 64, 64, 32, 32], 256x192 (the previous compact): 109 ms
#                                (9.2 FPS; runs 91-141 ms, 149 ms with one core busy), 46 M
# Rule: the largest resolution whose median stays >= ~15 FPS and whose every run (one core
# busy included) stays >= 10 FPS. 5 cm at 3 m = 525 * (w / 640) * 0.05 / 3 px.
# The roi part (4-15 ms here) is an artefact of random weights (~10,000 road fragments);
# roi_mask takes 0.15-0.3 ms on a road-like map: total less roi is 59 ms here (~16.5 FPS).
# Capacity: 2.1 M (stage 1) and 6.3 M (stage 2) parameters against 22.6 M for a ResNet-18
# RedNet: how well it segments 5 cm obstacles is not known until training (a later issue).
# Alternative with more capacity: `encoder: resnet18` in both stages with decoder_channels
# [128, 64, 64, 32, 32] at 256x192 (the numbers above).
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
