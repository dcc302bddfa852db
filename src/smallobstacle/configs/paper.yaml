# Back half (Sec. 3.3-3.4): the paper's coefficients.
postprocess:
  k1: 0.0125        # 1/80, closing
  k2: 0.0208333333  # 1/48, erosion
  k3: 0.015625      # 1/64, dilation
planning:
  alpha: 0.0416666667  # 1/24, T = alpha * w
  destination: reachable
  mu_r: 200.0
  mu_a: 1.0
  step_px: 8.0
  max_iters: 400
  robot_width_m: 0.5
  robot_width_px: 24
  rotate_deg: 15.0
