# Back half (Sec. 3.3-3.4): the paper's coefficients.
postprocess:
  k1: 0.0125        # 1/80, closing
  k2: 0.0208333333  # 1/48, erosion
  k3: 0.015625      # 1/64, dilation
  mode: keep_obstacles  # the closing keeps stage 2's obstacles (planning/morphology.py; paper: Eqs. 7-8)
  keep_min_area_px: 25  # components of at least 25 px kept (docs/results.md, morphology modes)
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
  fallback: route  # APF failed: least-cost route on the inflated map (beyond the paper)
  route_cell_px: 4  # the route's search cells (planning/route.py; 1 = every pixel)
  plan_width_px: 320  # plan on the road image shrunk to 320 wide, the network's (planning/backhalf.py)
# Network (Sec. 3.1, 4.1) sized for two CPU cores: one model for indoors and outdoors
# (13 stage-1 classes), MobileNetV3-Small stage 1 (it only has to find the road), an
# ImageNet-pretrained EfficientNet-Lite0 stage 2 (the small obstacles), narrow decoders,
# 320x240. Why these, with the measurements behind the choice: docs/benchmarks.md.
model:
  scene: both              # stage-1 classes: smallobstacle.labels.SCENE_CLASSES (indoor + outdoor)
  width: 320
  height: 240              # padded to 256 inside the network (a multiple of 32)
  max_depth: 10.0          # metres mapped to 1.0 (smallobstacle.models.preprocess)
  depth_encoding: hha      # the depth branches read HHA (smallobstacle.geometry.hha); paper: depth
  fusion: sum              # f_RGB + f_D, element-wise
  obstacle_min_height_m: 0.02  # obstacle pixels within 2 cm of the ground plane: road (docs/results.md, the ablation); paper: null
  backbone_weights: null   # ImageNet init of both stages (a stage's own key wins)
  stage1:
    encoder: mobilenet_v3_small
    decoder_channels: [96, 48, 32, 24, 16]    # widths at strides 32, 16, 8, 4, 2
    decoder_blocks: [1, 1, 1, 1, 1]           # residual blocks per decoder stage
  stage2:
    encoder: efficientnet_lite0
    backbone_weights: imagenet                # the weights packaged on PyPI
    roi_crop: [240, 480]   # [h, w]: the ROI's box cut from the full frame at this budget (crop.py)
    decoder_channels: [96, 48, 32, 24, 16]
    decoder_blocks: [1, 1, 1, 1, 1]
  flow:                    # Eq. 1 propagation (smallobstacle.models.flow.FlowConfig)
    enabled: true          # false: stage 1 is plain RedNet (no flow network)
    width: 24              # first-stage channels of the light FlowNetS-style net
    input_scale: 0.5       # the two RGB frames are read at 1/2; flow comes out at 1/4
    scene_cut: 0.15        # no propagation if mean |I_c - warp(I_p)| (0-1 intensity) > this
# Training (Sec. 4.1; smallobstacle.training.trainer.TrainConfig). Not the paper's SGD:
# a two-hour CPU budget, so AdamW with a cosine schedule over the budget (README).
train:
  optimizer: adamw
  lr_stage1: 0.001         # stage 1 and the flow network
  lr_stage2: 0.0005        # stage 2 (pretrained encoder)
  weight_decay: 0.0001
  schedule: cosine         # over --epochs or --minutes, whichever ends the run
  warmup_steps: 50
  batch_size: 8            # per process
  epochs: 30
  stage2_class_weights: [1.0, 3.0, 1.0]   # road, obstacle, others: obstacles are few pixels
  predicted_roi_p: 0.3     # stage 2 sees stage 1's predicted ROI this often, else the true one
  flow_loss_weight: 0.5
  checkpoint_minutes: 5.0
  val_frames: 48
  seed: 0
# Augmentation (Sec. 3.2, 4.1; smallobstacle.training.augment.Augment).
augment:
  scale: [1.0, 1.4]        # random scale, then a random crop to the network input
  flip_p: 0.5
  depth_dropout_p: 0.5     # real-sensor depth holes on half the samples
  blur_p: 0.5              # Eqs. 5-6 linear motion blur
  blur_lengths: [3, 5]     # px at 320x240: the paper's 3-7 px at 640x480, halved and rounded up
  blur_angle_deg: 180.0
  brightness: 0.25
  contrast: 0.25
  saturation: 0.25
  obstacle_crop_p: 0.0     # chance that a crop keeps an obstacle in view (recipes: docs/benchmarks.md)
  ramp: 0.0                # fraction of the budget over which the augmentations grow (0: all on)
