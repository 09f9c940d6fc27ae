# Parameters of the whole pipeline (tracker_node -> segmentation_node), one section per node.
# segmentation_node: as config/segmentation_node.yaml.
segmentation_node:
  ros__parameters:
    features_topic: /features
    labels_topic: /segmentation/labels
    poses_topic: /segmentation/poses
    objects_topic: /segmentation/objects
    diagnostics_topic: /diagnostics
    publish_image: false
    image_topic: /camera/image_raw
    debug_image_topic: /segmentation/image
    features_qos: reliable
    features_queue_depth: 10
    image_qos: sensor_data
    queue_size: 5
    light_poses_when_behind: true        # frames waiting: pose without a refit (catch up, drop none)
    max_features: 3000                    # more per frame: the longest-lived are kept, the rest labelled -1
    blas_threads: 1
    diagnostics_period: 1.0
    method: sim
    segmenter_params: '{}'
    window_frames: 30
    run_every: 1
    min_frames: 12
    first_model_fits: 2                  # fits agreeing on the object count before the first labels (1 = the first fit)
    min_track_frames: 8
    coverage: 0.0                         # 0 = by camera model: 0.7 affine, 0.8 perspective
    n_objects: 0
    min_assign_frames: 3
    assign_threshold: 4.0
    spatial_neighbours: 5
    young_confidence: 0.5                # younger features: posterior needed for a label
    reacquire_radius: 6.0                # px: a new feature where a lost track went takes its label
    reacquire_frames: 6                  # frames a lost track is remembered for that
    reacquire_confidence: 0.9            # (as a prior of this weight), 0 px = off
    min_overlap: 3
    id_memory: 30
    order_gain: 3.0                       # model order: evidence one more object needs (noise units)
    order_persistence: 5                  # model order: frames a change must persist
    order_noise_floor: 0.3                # model order: pixel noise assumed at least
    order_coherence: 2.0                  # model order: worst group residual, noise units
    order_split_ratio: 3.0                # model order: perspective guard on new objects, 0 = off
    order_split_gate: 3.0                 # model order: split gain a group needs to be compared
    compute_poses: true
    pose_history: 90                     # frames of tracks the poses may be fitted over
    pose_accel_std: 0.0                  # rad/s^2 the pose filter allows (try 0.5 for slow bodies that hide), 0 = off
    hiding_accel_std: 1.0                # rad/s^2 the same filter for hiding objects only (behind another, leaving), 0 = off
    camera_model: weak-perspective   # or orthographic (affine), or perspective for close-ups (labels checked on epipolar geometry)
    epipolar_check: auto                 # auto (with perspective only) | on | off
    background_fit: process
    segmenter_worker: process             # process | thread: where the per-frame segmentation runs
tracker_node:
  ros__parameters: {}
