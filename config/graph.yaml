# ROS 2 parameter file of the default graph (namespace /mpr): ros2 run mpr_ros <node> --ros-args
#   -r __ns:=/mpr --params-file config/graph.yaml   (the keys below match nodes in any namespace)
# Defaults as declared by the nodes; the README's topic table lists what each topic carries.
# (No '/**:' block: rcl files -p overrides under '/**', and a '/**' block of the file would then be
# overridden by the node blocks below, so -p would stop working.)
/**/simulator_bridge:
  ros__parameters:
    executor: events         # 'events' (rclpy's EventsExecutor) or 'single' (SingleThreadedExecutor)
    env: push                # push, keep or football (football needs the extra: scripts/football-install)
    opponents: test          # 'train', 'test' (d = 0.5) or a comma list of d such as '0.1,0.3';
                             # football: shooter ids such as '3,4' ('train' 0,0,1,2; 'test' 3..9)
    pool: ""                 # football: shooter pool folder; empty = the shipped mpr_ros/data/football_pool
    seed: 0
    episodes: 10             # 0 = run forever
    action_timeout: 5.0      # s; then re-publish the step's observation, up to max_retries times
    max_retries: 3           # then the episode ends with status=aborted
    min_subscribers: 2       # encoder_node + agent_node (3 with trainer_node)
    min_episode_subscribers: 0   # 0: as min_subscribers; the launcher adds its monitor
    startup_timeout: 120.0
    publish_clock: true
    source: ""               # what its episode events name as their source; empty = the node's namespace
/**/encoder_node:
  ros__parameters:
    executor: events         # 'events' (rclpy's EventsExecutor) or 'single' (SingleThreadedExecutor)
    autostart: true          # configure and activate at start-up; false: wait for the lifecycle
                             # transitions (mpr_graph sets false and drives them)
    env: ""                  # optional check against the checkpoint's spec; empty = the spec alone decides
    checkpoint: ""           # empty = the one shipped for env (mpr_ros/data/; Push's when env is empty)
    novelty_threshold: 0.0   # 0 = the checkpoint's largest d2 between training opponents
/**/agent_node:
  ros__parameters:
    executor: events         # 'events' (rclpy's EventsExecutor) or 'single' (SingleThreadedExecutor)
    autostart: true          # configure and activate at start-up; false: wait for the lifecycle
                             # transitions (mpr_graph sets false and drives them)
    env: push                # push, keep or football: as the bridge's
    checkpoint: ""           # empty = the one shipped for env (mpr_ros/data/)
    epsilon: 0.0
    seed: 0
/**/recorder:
  ros__parameters:
    executor: events         # 'events' or 'single' (the recorder's callbacks cost 3.4x more on it)
    timestamps: middleware   # log/publish time: 'middleware' (receive and source times) or 'receive'
    output: ""               # bag directory to create (mpr_graph --record BAG sets it)
    topics: ""               # comma list; empty = every topic of the graph
    chunk_size: 786432       # bytes per MCAP chunk
    flush_interval: 1.0      # s; a chunk is written out at the latest after this
    compression: zstd        # zstd, lz4 or none
    wait_for: ""             # topics whose publishers must match before "recorder ready" (mpr_graph sets it)
    namespaces: ""           # a fleet: namespaces to record, [/robot1,/robot2]; empty = the node's own
