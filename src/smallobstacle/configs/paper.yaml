# Back half (Sec. 3.3-3.4): the paper's coefficients.
postprocess:
  k1: 0.0125        # 1/80, closing
  k2: 0.0208333333  # 1/48, erosion
  k3: 0.015625      # 1/64, dilation
planning:
  alpha: 0.0416666667  # 1/24, T = alpha * w
  destination: paper   # Eqs. 9-12 literally, on all road in the image
  mu_r: 1.0     # only mu_a / mu_r matters (see PlanningConfig)
  mu_a: 100.0
  step_px: 8.0
  max_iters: 400
  robot_width_m: 0.5
  robot_width_fraction: 0.03125  # 1/32 of w (20 px at 640) < alpha, see PlanningConfig
  rotate_deg: 15.0
  fallback: none  # the APF alone: the robot turns 15 deg when it fails
  plan_width_px: null  # plan at the image's own resolution
# Network (Sec. 3.1, 4.1): ResNet-50 stage 1, ResNet-34 stage 2, original RedNet decoder,
# 640x480 input. Typed by smallobstacle.models.config.model_config.
model:
  scene: indoor            # stage-1 classes: smallobstacle.labels.SCENE_CLASSES (6 indoor)
  width: 640
  height: 480
  max_depth: 10.0          # metres mapped to 1.0 (smallobstacle.models.preprocess)
  depth_encoding: depth    # the paper's input: depth (smallobstacle.geometry.hha for hha)
  fusion: sum              # f_RGB + f_D, element-wise
  backbone_weights: null   # ImageNet init: null, a torchvision .pth/.safetensors, or hub
  stage1:
    encoder: resnet50
  stage2:
    encoder: resnet34
  flow:                    # Eq. 1 propagation (smallobstacle.models.flow.FlowConfig)
    enabled: true          # false: stage 1 is plain RedNet (no flow network)
    width: 24              # light FlowNetS-style net: 0.46 M params, 0.7 GFLOP at 320x240
    input_scale: 0.5       # the two RGB frames are read at 1/2; flow comes out at 1/4
    scene_cut: 0.15        # no propagation if mean |I_c - warp(I_p)| (0-1 intensity) > this
# Training as the paper (Sec. 4.1): SGD, lr 0.002 (stage 1) / 0.0002 (stage 2), x0.8 every
# 50 epochs, batch 10 (the paper's total over 4 GPUs), motion blur 3/5/7 px on every sample.
train:
  optimizer: sgd
  lr_stage1: 0.002
  lr_stage2: 0.0002
  momentum: 0.9
  schedule: step
  step_epochs: 50
  step_gamma: 0.8
  batch_size: 10
  epochs: 200
augment:
  blur_p: 1.0
  blur_lengths: [3, 5, 7]
