"""Camera geometry, one home for every part that needs it (readers, planner, models).

* :mod:`~smallobstacle.geometry.plane`: the ground plane from a depth image (RANSAC,
  tracked over frames: :class:`GroundPlaneTracker`) and the height of every reading
  above it;
* :mod:`~smallobstacle.geometry.ground`: pixels ↔ robot-frame metres on a flat ground for
  a camera at a known height and pitch (:class:`GroundModel`, the planner's metric paths);
* :mod:`~smallobstacle.geometry.camera`: each frame's intrinsics and mounting, from the
  source, the user's flags or the tracked plane (:class:`CameraGeometry`);
* :mod:`~smallobstacle.geometry.hha`: Gupta et al.'s HHA encoding of depth for the
  network's depth branch;
* :mod:`~smallobstacle.geometry.transforms`: a robot's TF tree (rigid transforms by stamp)
  and the camera's mounting on it, its ground point's offset from ``base_link`` included
  (:func:`camera_mounting`, REP 103's optical frames);
* :mod:`~smallobstacle.geometry.poses`: planar odometry poses over time
  (:class:`PoseHistory`) and their composition (:func:`compose_pose`).

It imports only :mod:`smallobstacle.frame` (and numpy, scipy, OpenCV), so the readers, the
planner and the models all build on it, never the reverse.
"""
