# tracker_node parameters (defaults). Ranges and meanings: `ros2 param describe`, or
# ms_ros/nodes/tracker_node.py (_PARAMS). Topic and QoS parameters are read once at start.
tracker_node:
  ros__parameters:
    image_topic: /camera/image_raw        # a .../compressed topic selects CompressedImage
    compressed: false
    camera_info_topic: /camera/camera_info  # "" = none
    features_topic: /features
    image_qos: sensor_data                # sensor_data | reliable | best_effort
    image_queue_depth: 1                  # 1: keep only the newest frame (flat latency)
    publish_debug_image: false
    debug_image_topic: /tracker/image
    diagnostics_period: 1.0               # s
    opencv_threads: 1                     # OpenCV threads of the process (1 spends the least CPU)
    # KLT (ms_ros/tracking/klt.py)
    max_features: 300
    min_features: 285                     # re-detect corners below this many tracks (small batches keep the window long)
    quality_level: 0.01
    min_distance: 8.0                     # px
    block_size: 7
    win_size: 15                          # px, odd; small windows stay on one surface
    max_level: 3
    fb_threshold: 1.0                     # px forward-backward error
    sigma_floor: 0.1                      # px
    ncc_threshold: 0.8                    # drop a track whose patch no longer matches (0 = off)
    ncc_patch: 11                         # px, odd: side of the appearance patch
    ncc_refresh: 10                       # frames between renewals of the verified appearance
    merge_distance: 0.0                   # px: drop both of two closer tracks (0 = off)
    retry_win_size: 7                     # px, odd: LK window of the second try (0 = off)
    affine_patch: 15                      # px, odd: template aligned each frame against drift (0 = off)
    affine_ncc: 0.85                      # correlation an alignment needs to move the track
    affine_max_shift: 1.0                 # px: largest move of an alignment from the LK position
    affine_every: 2                       # frames between alignments of one track (in turn)
    affine_retire: 3.0                    # retire a track this many times less alike than its best alignment (0 = off)
    affine_retire_after: 3                # failed alignments in a row before a track is retired
