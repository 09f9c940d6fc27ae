# bag_player parameters (defaults); see ms_ros/nodes/bag_player.py.
bag_player:
  ros__parameters:
    bag: ""                  # rosbag2 directory, .mcap or ROS 1 .bag (required)
    rate: 1.0                # 1 = real time; 0 = wait for ack_topics after every frame
    topics: [""]             # [""] = every topic of the bag
    image_topic: ""          # frame topic; "" = the image topic found by type, else /features
    publish_clock: true      # /clock from bag time (for use_sim_time)
    ack_topics: [""]         # rate 0: topics echoing each frame's stamp, e.g. [/segmentation/labels]
    warmup_ack_topics: [""]  # rate 0: enough until ack_topics first answer, e.g. [/features]
    max_in_flight: 1         # rate 0: frames published ahead of their acknowledgement
    ack_timeout: 2.0         # s, then the frame counts as lost and playing goes on
    wait_for_subscribers: 0  # start once every played topic has this many subscribers
    start_timeout: 5.0       # s
    autostart: true
