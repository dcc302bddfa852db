"""ROS 2 output: plans as ``nav_msgs/Path``, ``geometry_msgs/Twist`` and overlay images
(:mod:`~smallobstacle.ros2.messages`, also written as a bag by ``run --out-bag``) and the
``smallobstacle-ros2`` node (:mod:`~smallobstacle.ros2.node`, needs ``rclpy``)."""
