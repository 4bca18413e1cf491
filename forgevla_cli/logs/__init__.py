"""Robot logs: readers for ROS1, ROS2, MCAP and robomimic/LIBERO HDF5, message decoding, time alignment."""
