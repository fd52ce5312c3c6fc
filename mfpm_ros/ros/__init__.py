"""The ROS side: the processing pipeline shared by the node and the replay tool (``pipeline``), the
node (``node``) with its parameters (``parameters``), hand-over queue (``frame_queue``) and Fast
DDS setting (``fast_dds``), and child processes on a private ROS domain (``processes``)."""
