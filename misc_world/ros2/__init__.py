"""A ROS 2 view of a MISC run: rmw_zenoh topics and MCAP recordings (``misc-ros2``; see ``node``)."""
