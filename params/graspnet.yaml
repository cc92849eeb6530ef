# grasp_detector with the graspnet network.
# GraspNet: Dilated Dense Fire encoder-decoder segmenting grasp affordances; rectangles from the mask's blobs.
#
#   grasp_node --ros-args --params-file params/graspnet.yaml
#
# Every parameter can also be set with -p name:=value, or at run time through ROS parameter
# services (rclpy, ros2 param), except those marked "start-up only".
grasp_detector:
  ros__parameters:
    # Network: resnet_grid, resnet_unimodal, resnet_multimodal or graspnet.
    model: graspnet
    # Bundle (.bpk) to load; empty for the shipped one, weights/graspnet.bpk.
    # Setting model or weights at run time loads the new network beside the old one; a bundle
    # that does not load is refused with the reason and the old network keeps serving.
    weights: ""
    # CPU backend: fused (our kernels, fastest, default), flex or ndarray (burn).
    backend: fused

    # Proposals: auto (the model's own: depth_segment for the regressors, which place one
    # rectangle per crop, center for the others), center (Cornell-style square crop at the
    # centre), full (the whole frame) or depth_segment (objects standing on the table fitted to
    # the depth, one square crop each; the centre crop on a frame without depth or where nothing
    # stands out of it).
    proposal_mode: auto
    # Side of the centre crop in pixels of a 640x480 frame (scaled with the width); also the
    # smallest depth_segment crop, so objects keep the scale the network was trained at.
    crop_size: 320.0
    # depth_segment: an object's least crop shrinks by crop_depth / depth where the depth around
    # it is farther than crop_depth (m), so a far object fills its crop as a near one does;
    # 0 never, -1 the model's own (1.2 for the regressors, 0 for the others).
    crop_depth: -1.0
    # depth_segment: most objects per frame, least height above the table (m), and at least
    # that many times the depth noise measured on the frame, box margin.
    max_proposals: 4
    segment_min_height: 0.012
    segment_noise_factor: 5.0
    segment_margin: 0.15

    # Decoding: grasps scoring below score_threshold are dropped; at most top_k are published,
    # after non-maximum suppression at nms_iou; max_per_proposal > 0 caps grasps per object.
    score_threshold: 0.0
    top_k: 5
    nms_iou: 0.3
    max_per_proposal: 0

    # RGB and depth are paired when their stamps differ by at most this many milliseconds.
    sync_slop_ms: 30.0
    # Seconds an RGB image waits for its depth; after that (no depth topic, depth stopped) it is
    # processed alone, colour only: GraspDetections.inputs is "rgb" and no grasp has a pose.
    # While no depth has arrived for as long, each RGB image waits only 10 ms. Keep it above
    # the depth stream's period. A depth image with no valid pixel is served colour only too.
    # 0 or less: RGB is never processed without depth.
    depth_timeout: 0.5
    # Camera topics' QoS (start-up only): best_effort (ROS sensor-data profile) or reliable,
    # and the history depth.
    qos_reliability: best_effort
    qos_depth: 5
    # How images arrive (start-up only), as image_transport names it: raw (sensor_msgs/Image on
    # rgb/image and depth/image) or compressed (sensor_msgs/CompressedImage on
    # rgb/image/compressed, jpeg or png, and depth/image/compressedDepth, png).
    image_transport: raw
    # Inference threads (start-up only); 0 for one per core.
    threads: 0
    # Also publish an rgb8 picture of the grasps on "overlay".
    publish_overlay: false
    # Publish "grasp_markers" (visualization_msgs/MarkerArray): each grasp with a 3D pose as a
    # gripper in the camera's optical frame, for RViz. Needs camera_info.
    publish_markers: true
    # Test-time augmentation: each crop also seen mirrored, turned 90 degrees and at 0.9 scale,
    # one batch, candidates re-scored by the views that agree (about 3x the inference time).
    tta: true
    # Fit each opening to the object under it (its extent plus a margin, centred on it). With
    # depth, also demote grasps whose centre is off the object; colour only, only where the
    # background around the grasp is plain (and not for graspnet: its opening is its mask's
    # extent).
    refine_openings: true
    # Network interfaces DDS uses (start-up only): auto (the one discovery is routed out of;
    # loopback without a route or with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), loopback (this
    # host only), all, or a list of interface addresses (see README "Network interfaces").
    dds_interfaces: [auto]
