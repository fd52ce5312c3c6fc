"""MCAP bags without rosbag2: reading and writing (``mcap_io``), the bag generator
(``make_bag``), offline replay through the pipeline (``replay``), play and record over DDS
(``play_record``), scoring against a bag's ground truth (``evaluate``), and the soak test
(``soak``)."""
