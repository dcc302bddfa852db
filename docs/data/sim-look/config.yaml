postprocess:
  k1: 0.0125
  k2: 0.0208333333
  k3: 0.015625
  mode: keep_obstacles
  keep_min_area_px: 25
planning:
  alpha: 0.0416666667
  destination: reachable
  mu_r: 1.0
  mu_a: 100.0
  step_px: 8.0
  max_iters: 400
  robot_width_m: 0.5
  robot_width_fraction: 0.03125
  rotate_deg: 15.0
  fallback: route
  route_cell_px: 4
model:
  scene: both
  width: 320
  height: 240
  max_depth: 10.0
  depth_encoding: hha
  fusion: sum
  backbone_weights: null
  stage1:
    encoder: mobilenet_v3_small
    decoder_channels:
    - 96
    - 48
    - 32
    - 24
    - 16
    decoder_blocks:
    - 1
    - 1
    - 1
    - 1
    - 1
  stage2:
    encoder: efficientnet_lite0
    backbone_weights: imagenet
    decoder_channels:
    - 96
    - 48
    - 32
    - 24
    - 16
    decoder_blocks:
    - 1
    - 1
    - 1
    - 1
    - 1
    roi_crop:
    - 240
    - 480
  flow:
    enabled: true
    width: 24
    input_scale: 0.5
    scene_cut: 0.15
  obstacle_min_height_m: 0.02
train:
  optimizer: adamw
  lr_stage1: 0.001
  lr_stage2: 0.0003
  weight_decay: 0.0001
  schedule: cosine
  warmup_steps: 0
  batch_size: 8
  epochs: 30
  stage2_class_weights:
  - 1.0
  - 3.0
  - 1.0
  predicted_roi_p: 0.3
  flow_loss_weight: 0.5
  checkpoint_minutes: 5.0
  val_frames: 48
  seed: 0
augment:
  scale:
  - 1.0
  - 1.4
  flip_p: 0.5
  depth_dropout_p: 0.5
  blur_p: 0.5
  blur_lengths:
  - 3
  - 5
  blur_angle_deg: 180.0
  brightness: 0.25
  contrast: 0.25
  saturation: 0.25
name: compact
