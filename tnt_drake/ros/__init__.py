"""ROS 2 interoperability without ROS: messages <-> maps, costmaps and trajectories
(:mod:`.convert`, pure functions), and bags read and written with ``rosbags`` (:mod:`.bags`).

Needs the ``ros`` extra (``pip install 'tnt-drake[ros]'``); importing this package does
not, the functions that need rosbags say so when it is missing.
"""
