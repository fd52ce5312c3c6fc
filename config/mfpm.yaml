# mfpm_node parameters with their defaults (node name `mfpm`). Load with
#   ros2 run mfpm_ros mfpm_node --ros-args --params-file config/mfpm.yaml
# or through launch/mfpm.launch.py. Ranges and descriptions: `ros2 param describe /mfpm <name>`.
mfpm:
  ros__parameters:
    # Message type on `keypoints` (read-only): float32_multiarray | pose_array | yolo |
    # hri_skeleton2d | openpose_ros | openpose_ros2 (third-party types need their package built).
    input_type: float32_multiarray
    # Keypoint order for float32_multiarray / pose_array: auto (from the count) | body25 |
    # coco17 | coco18.
    keypoint_layout: auto
    # Body model file (SMPL .npz/.pkl); empty = the shipped open model.
    model_path: ""
    # Pose prior: open = the shipped mixture learned from CMU motion capture; ranges =
    # anatomical range limits and a pull to a neutral pose (no data).
    pose_prior: open
    # SMPLify pose prior gmm_08.pkl; empty = the prior pose_prior names.
    gmm_path: ""
    # Pinhole camera used until a sensor_msgs/CameraInfo arrives on `camera_info`
    # (principal point at the image centre).
    focal_length_px: 1000.0
    image_width: 1280
    image_height: 720
    # Optical frame id of the outputs for inputs without a header (float32_multiarray), until a
    # CameraInfo gives one.
    camera_frame: camera_optical_frame
    # MFPM energy terms.
    use_head_term: true
    use_orientation_term: true
    # Where a cold fit (a new person, a lost track) starts: lifter = the learned initial pose
    # from the keypoints (mfpm_ros/data/open_lifter.npz) | torso = a neutral pose placed by the
    # shoulders and hips.
    init: lifter
    # Pull of a tracked person's fit towards each frame's lifted pose, a fraction of the cold
    # fit's (init lifter); 0 = no lift for tracked people (faster, less accurate tracks).
    warm_lifter_pull: 0.3
    # Mesh markers (namespace `mesh`), at most mesh_rate_hz so the mesh never caps the joint rate.
    publish_mesh: true
    mesh_rate_hz: 10.0
    # display: the model's coarser display mesh (open model: 8000 faces); full: all 24724.
    mesh_resolution: display
    # Mesh opacity (1 = opaque; translucent meshes make viewers turn depth writes off).
    mesh_alpha: 1.0
    # Marker lifetime in seconds so stale bodies disappear (0 = forever).
    marker_lifetime_s: 0.5
    max_people: 10
    # Keypoint subscription reliability (read-only): reliable | best_effort.
    input_qos: reliable
    # latest: fit the newest frame, count the skipped ones (live robots);
    # none: fit every frame in order (replay, tests).
    drop_policy: latest
    # cpu | cuda
    device: cpu
    # Broadcast camera_link -> camera_frame (and world -> camera_link when camera_height_m > 0)
    # on /tf_static, for viewing without a URDF; needs tf2_msgs (read-only).
    publish_camera_tf: false
    camera_height_m: 0.0
    camera_pitch_deg: 0.0
